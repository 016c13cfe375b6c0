//! The Zarr v3 stores (`solution.zarr`, `mc.zarr`, `modes.zarr`; layout in
//! `docs/outputs.md`): written under a temporary name in the output directory and renamed
//! into place only when complete ([`crate::atomic`]), so a failed or interrupted run never
//! replaces a good result with a half-written one.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use fp_core::grid::{Axis, Dofs, Grid};
use fp_core::run::Frame;
use serde_json::{json, Map, Value};
use zarrs::array::{Array, ArrayBuilder};
use zarrs::filesystem::FilesystemStore;
use zarrs::group::GroupBuilder;

use crate::atomic::{commit, temp_path};

type Store = FilesystemStore;

/// Group attributes of `solution.zarr`: the config (TOML source and parsed), version,
/// model and scheme.
pub fn store_attrs(
    source_toml: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
) -> Map<String, Value> {
    let mut attrs = Map::new();
    attrs.insert("fpgait_version".into(), json!(fp_core::VERSION));
    attrs.insert("config_toml".into(), json!(source_toml));
    attrs.insert(
        "config".into(),
        serde_json::to_value(config).unwrap_or(Value::Null),
    );
    attrs.insert("model".into(), json!(p.model.name()));
    attrs.insert(
        "scheme".into(),
        json!({"name": p.scheme.scheme, "splitting": p.scheme.splitting, "cfl": p.scheme.cfl_max, "limiter": p.scheme.limiter}),
    );
    attrs.insert(
        "equation".into(),
        match p.telegraph {
            None => json!({"name": "fokker_planck"}),
            Some((tau, rate)) => json!({"name": "telegraph", "tau_c": tau, "initial_rate": rate}),
        },
    );
    attrs
}

/// Array metadata without zarrs' own provenance attribute, so the store's attrs are
/// exactly the ones fpgait documents (and the Python API reproduces).
fn meta_opts() -> zarrs::array::ArrayMetadataOptions {
    zarrs::array::ArrayMetadataOptions::default().with_include_zarrs_metadata(false)
}

/// Names of the dimensions for a grid.
pub fn dims(grid: &Grid) -> Vec<&'static str> {
    match grid.dofs {
        Dofs::Two => vec!["theta_h", "theta_k", "omega_h", "omega_k"],
        Dofs::One => vec!["theta", "omega"],
    }
}

fn err<E: std::fmt::Display>(e: E) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

/// A 1D variable of a store besides the densities, with its attributes. The Python API
/// builds the same variables from these, so both carry one definition.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    /// Its dimension (`time`, `path`).
    pub dim: &'static str,
    pub values: Vec<f64>,
    pub units: &'static str,
    pub long_name: String,
}

impl Series {
    pub fn new(
        name: impl Into<String>,
        dim: &'static str,
        values: Vec<f64>,
        units: &'static str,
        long_name: impl Into<String>,
    ) -> Self {
        Series {
            name: name.into(),
            dim,
            values,
            units,
            long_name: long_name.into(),
        }
    }
}

/// Streams frames into a Zarr v3 store under a temporary name.
pub struct ZarrWriter {
    store: Arc<Store>,
    tmp: PathBuf,
    dst: PathBuf,
    grid: Grid,
    full: bool,
    arrays: Vec<(String, Array<Store>)>,
}

impl ZarrWriter {
    /// Create the store with all arrays for `n_frames` frames at `times`.
    pub fn create(
        dst: &Path,
        grid: &Grid,
        times: &[f64],
        full_density: bool,
        attrs: Map<String, Value>,
    ) -> std::io::Result<Self> {
        Self::create_with_lead(dst, grid, ("time", "s", "time"), times, full_density, attrs)
    }

    /// As [`create`](Self::create) with another leading dimension than time: `lead` is
    /// `(name, units, long name)` (e.g. the `mode` index of `modes.zarr`).
    pub fn create_with_lead(
        dst: &Path,
        grid: &Grid,
        lead: (&str, &str, &str),
        times: &[f64],
        full_density: bool,
        attrs: Map<String, Value>,
    ) -> std::io::Result<Self> {
        Self::build(temp_path(dst), dst, grid, lead, times, full_density, attrs)
    }

    /// As [`create`](Self::create), the store written at `work` (a path that outlives
    /// this process, e.g. a checkpoint's) until [`finish`](Self::finish) moves it to
    /// `dst`.
    pub fn create_at(
        work: &Path,
        dst: &Path,
        grid: &Grid,
        times: &[f64],
        full_density: bool,
        attrs: Map<String, Value>,
    ) -> std::io::Result<Self> {
        let lead = ("time", "s", "time");
        Self::build(
            work.to_path_buf(),
            dst,
            grid,
            lead,
            times,
            full_density,
            attrs,
        )
    }

    /// The store at `work` written by [`create_at`](Self::create_at) for the same grid,
    /// opened to go on writing frames.
    pub fn reopen(
        work: &Path,
        dst: &Path,
        grid: &Grid,
        n_frames: usize,
        full_density: bool,
    ) -> std::io::Result<Self> {
        let store = Arc::new(FilesystemStore::new(work).map_err(err)?);
        let full = full_density || grid.dofs == Dofs::One;
        let mut arrays = Vec::new();
        for (name, ..) in frame_vars(grid, "time", n_frames as u64, full) {
            let a = Array::open(store.clone(), &format!("/{name}")).map_err(err)?;
            arrays.push((name, a));
        }
        Ok(ZarrWriter {
            store,
            tmp: work.to_path_buf(),
            dst: dst.to_path_buf(),
            grid: grid.clone(),
            full,
            arrays,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        work: PathBuf,
        dst: &Path,
        grid: &Grid,
        lead: (&str, &str, &str),
        times: &[f64],
        full_density: bool,
        attrs: Map<String, Value>,
    ) -> std::io::Result<Self> {
        let (lead_name, lead_unit, lead_long) = lead;
        let nt = times.len() as u64;
        let full = full_density || grid.dofs == Dofs::One;
        let (mut w, deg_names) = Self::open_at(work, dst, grid, attrs)?;
        w.full = full;
        w.coord(lead_name, &[lead_name], times, lead_unit, lead_long)?;
        let vars = frame_vars(grid, lead_name, nt, full);
        for (name, vd, shape, unit) in vars {
            let mut chunk = shape.clone();
            chunk[0] = 1;
            let coords: Vec<&str> = deg_names
                .iter()
                .filter(|dn| vd.iter().any(|d| dn.trim_end_matches("_deg") == *d))
                .map(|s| s.as_str())
                .collect();
            let attrs = json!({
                "units": unit,
                "long_name": format!("probability density {name}"),
                "coordinates": coords.join(" "),
            });
            let a = ArrayBuilder::new(shape, chunk, zarrs::array::data_type::float64(), f64::NAN)
                .dimension_names(Some(vd))
                .attributes(attrs.as_object().unwrap().clone())
                .build(w.store.clone(), &format!("/{name}"))
                .map_err(err)?;
            a.store_metadata_opt(&meta_opts()).map_err(err)?;
            w.arrays.push((name, a));
        }
        Ok(w)
    }

    /// A store with the grid's axis coordinates (radians and `_deg` twins) and no
    /// variables yet; add whole arrays with [`add_array`](Self::add_array).
    pub fn create_plain(
        dst: &Path,
        grid: &Grid,
        attrs: Map<String, Value>,
    ) -> std::io::Result<Self> {
        Ok(Self::open(dst, grid, attrs)?.0)
    }

    /// The group under its temporary name with its attributes and the axis coordinates;
    /// also returns the names of the `_deg` coordinates.
    fn open(
        dst: &Path,
        grid: &Grid,
        attrs: Map<String, Value>,
    ) -> std::io::Result<(Self, Vec<String>)> {
        Self::open_at(temp_path(dst), dst, grid, attrs)
    }

    /// As [`open`](Self::open), the group written at `tmp`.
    fn open_at(
        tmp: PathBuf,
        dst: &Path,
        grid: &Grid,
        attrs: Map<String, Value>,
    ) -> std::io::Result<(Self, Vec<String>)> {
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)?;
        }
        std::fs::create_dir_all(&tmp)?;
        let store = Arc::new(FilesystemStore::new(&tmp).map_err(err)?);
        GroupBuilder::new()
            .attributes(attrs)
            .build(store.clone(), "/")
            .map_err(err)?
            .store_metadata()
            .map_err(err)?;
        let mut w = ZarrWriter {
            store,
            tmp,
            dst: dst.to_path_buf(),
            grid: grid.clone(),
            full: false,
            arrays: Vec::new(),
        };
        let deg = w.axis_coords()?;
        Ok((w, deg))
    }

    /// The axis coordinates of the grid and their `_deg` twins; returns the twins' names.
    fn axis_coords(&mut self) -> std::io::Result<Vec<String>> {
        let grid = self.grid.clone();
        let axes: Vec<Axis> = match grid.dofs {
            Dofs::Two => vec![Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK],
            Dofs::One => vec![Axis::ThetaH, Axis::OmegaH],
        };
        let mut deg_names = Vec::new();
        for (name, ax) in dims(&grid).iter().zip(&axes) {
            let c = grid.centres(*ax);
            let (unit, unit_deg) = if name.starts_with("theta") {
                ("rad", "deg")
            } else {
                ("rad/s", "deg/s")
            };
            self.coord(name, &[name], &c, unit, name)?;
            let cd: Vec<f64> = c.iter().map(|v| v.to_degrees()).collect();
            let dn = format!("{name}_deg");
            self.coord(&dn, &[name], &cd, unit_deg, &format!("{name} in degrees"))?;
            deg_names.push(dn);
        }
        Ok(deg_names)
    }

    /// Store a whole array `name` (C order, one chunk) over `dims` with `shape`.
    pub fn add_array(
        &mut self,
        name: &str,
        dims: &[&str],
        shape: Vec<u64>,
        values: &[f64],
        units: &str,
        long_name: &str,
    ) -> std::io::Result<()> {
        let coords: Vec<String> = dims
            .iter()
            .filter(|d| d.starts_with("theta") || d.starts_with("omega"))
            .map(|d| format!("{d}_deg"))
            .collect();
        let attrs =
            json!({"units": units, "long_name": long_name, "coordinates": coords.join(" ")});
        let zero = vec![0u64; shape.len()];
        let a = ArrayBuilder::new(
            shape.clone(),
            shape,
            zarrs::array::data_type::float64(),
            f64::NAN,
        )
        .dimension_names(Some(dims.to_vec()))
        .attributes(attrs.as_object().unwrap().clone())
        .build(self.store.clone(), &format!("/{name}"))
        .map_err(err)?;
        a.store_metadata_opt(&meta_opts()).map_err(err)?;
        a.store_chunk(&zero, values).map_err(err)?;
        Ok(())
    }

    /// Store a `uint8` array `name` over `dims` with `shape`, in chunks of `chunk`
    /// (C order; `values` the whole array).
    pub fn add_array_u8(
        &mut self,
        name: &str,
        dims: &[&str],
        shape: Vec<u64>,
        chunk: Vec<u64>,
        values: &[u8],
        long_name: &str,
    ) -> std::io::Result<()> {
        let attrs = json!({"units": "1", "long_name": long_name});
        let a = ArrayBuilder::new(
            shape.clone(),
            chunk.clone(),
            zarrs::array::data_type::uint8(),
            0u8,
        )
        .dimension_names(Some(dims.to_vec()))
        .attributes(attrs.as_object().unwrap().clone())
        .build(self.store.clone(), &format!("/{name}"))
        .map_err(err)?;
        a.store_metadata_opt(&meta_opts()).map_err(err)?;
        // Chunks split the leading axes only: each is a contiguous run of `values`.
        let inner: u64 = chunk.iter().product();
        let lead: Vec<u64> = shape.iter().zip(&chunk).map(|(s, c)| s / c).collect();
        let n_chunks: u64 = lead.iter().product();
        for k in 0..n_chunks {
            let mut idx = vec![0u64; shape.len()];
            let mut r = k;
            for a in (0..shape.len()).rev() {
                idx[a] = r % lead[a];
                r /= lead[a];
            }
            let s = (k * inner) as usize;
            a.store_chunk(&idx, &values[s..s + inner as usize])
                .map_err(err)?;
        }
        Ok(())
    }

    fn coord(
        &mut self,
        name: &str,
        d: &[&str],
        values: &[f64],
        unit: &str,
        long: &str,
    ) -> std::io::Result<()> {
        let n = values.len() as u64;
        let attrs = json!({"units": unit, "long_name": long});
        let a = ArrayBuilder::new(
            vec![n],
            vec![n.max(1)],
            zarrs::array::data_type::float64(),
            f64::NAN,
        )
        .dimension_names(Some(d.to_vec()))
        .attributes(attrs.as_object().unwrap().clone())
        .build(self.store.clone(), &format!("/{name}"))
        .map_err(err)?;
        a.store_metadata_opt(&meta_opts()).map_err(err)?;
        a.store_chunk(&[0], values).map_err(err)?;
        Ok(())
    }

    /// Store one frame.
    pub fn write_frame(&mut self, f: &Frame) -> std::io::Result<()> {
        let i = f.index as u64;
        for (name, a) in &self.arrays {
            let data: &[f64] = match (name.as_str(), self.grid.dofs) {
                ("p_theta", Dofs::Two) => &f.obs.p_theta,
                ("p_theta", Dofs::One) => &f.obs.p_theta_h,
                ("p_theta_h", _) => &f.obs.p_theta_h,
                ("p_theta_k", _) => &f.obs.p_theta_k,
                ("p_omega", _) => &f.obs.p_omega,
                ("p", _) => match f.density {
                    Some(p) => p,
                    None => return Err(err("full density requested but not provided")),
                },
                _ => continue,
            };
            let mut idx = vec![0u64; a.dimensionality()];
            idx[0] = i;
            a.store_chunk(&idx, data).map_err(err)?;
        }
        Ok(())
    }

    /// Add a 1D variable over its own dimension (written at once), e.g. the per-path
    /// functionals of a Monte Carlo store or the moving frame's path over `time`.
    pub fn add_series(&mut self, s: &Series) -> std::io::Result<()> {
        self.coord(&s.name, &[s.dim], &s.values, s.units, &s.long_name)
    }

    /// Whether the writer needs the full density in each frame.
    pub fn needs_density(&self) -> bool {
        self.full
    }

    /// Add consolidated metadata (so `xarray.open_zarr` needs no extra listing) and move
    /// the store into place.
    pub fn finish(self) -> std::io::Result<()> {
        self.finish_with(|attrs| {
            attrs.remove("partial");
        })
    }

    /// As [`finish`](Self::finish) for a stopped solve: the group attribute `partial`
    /// says how far it got (the frames not reached stay NaN).
    pub fn finish_partial(self, partial: Value) -> std::io::Result<()> {
        self.finish_with(|attrs| {
            attrs.insert("partial".into(), partial);
        })
    }

    fn finish_with(self, edit: impl FnOnce(&mut Map<String, Value>)) -> std::io::Result<()> {
        let root = self.tmp.join("zarr.json");
        let mut meta: Value = serde_json::from_str(&std::fs::read_to_string(&root)?)?;
        if let Some(a) = meta.get_mut("attributes").and_then(Value::as_object_mut) {
            edit(a);
        }
        let mut entries = Map::new();
        for entry in std::fs::read_dir(&self.tmp)? {
            let entry = entry?;
            let p = entry.path().join("zarr.json");
            if p.exists() {
                let v: Value = serde_json::from_str(&std::fs::read_to_string(&p)?)?;
                entries.insert(entry.file_name().to_string_lossy().to_string(), v);
            }
        }
        meta["consolidated_metadata"] =
            json!({"kind": "inline", "must_understand": false, "metadata": entries});
        std::fs::write(&root, serde_json::to_string_pretty(&meta)?)?;
        commit(&self.tmp, &self.dst)
    }

    /// Remove the temporary store (after an error or an interrupt).
    pub fn abandon(self) {
        let _ = std::fs::remove_dir_all(&self.tmp);
    }
}

/// The density variables of a store over `lead` (`nt` entries): name, dimensions, shape
/// and units.
#[allow(clippy::type_complexity)]
fn frame_vars<'a>(
    grid: &Grid,
    lead_name: &'a str,
    nt: u64,
    full: bool,
) -> Vec<(String, Vec<&'a str>, Vec<u64>, &'static str)> {
    let n = |ax: Axis| grid.n[ax as usize] as u64;
    let mut vars: Vec<(String, Vec<&str>, Vec<u64>, &'static str)> = Vec::new();
    match grid.dofs {
        Dofs::Two => {
            vars.push((
                "p_theta".into(),
                vec![lead_name, "theta_h", "theta_k"],
                vec![nt, n(Axis::ThetaH), n(Axis::ThetaK)],
                "1/rad^2",
            ));
            vars.push((
                "p_theta_h".into(),
                vec![lead_name, "theta_h"],
                vec![nt, n(Axis::ThetaH)],
                "1/rad",
            ));
            vars.push((
                "p_theta_k".into(),
                vec![lead_name, "theta_k"],
                vec![nt, n(Axis::ThetaK)],
                "1/rad",
            ));
            vars.push((
                "p_omega".into(),
                vec![lead_name, "omega_h", "omega_k"],
                vec![nt, n(Axis::OmegaH), n(Axis::OmegaK)],
                "s^2/rad^2",
            ));
            if full {
                vars.push((
                    "p".into(),
                    vec![lead_name, "theta_h", "theta_k", "omega_h", "omega_k"],
                    vec![
                        nt,
                        n(Axis::ThetaH),
                        n(Axis::ThetaK),
                        n(Axis::OmegaH),
                        n(Axis::OmegaK),
                    ],
                    "s^2/rad^4",
                ));
            }
        }
        Dofs::One => {
            vars.push((
                "p_theta".into(),
                vec![lead_name, "theta"],
                vec![nt, n(Axis::ThetaH)],
                "1/rad",
            ));
            vars.push((
                "p_omega".into(),
                vec![lead_name, "omega"],
                vec![nt, n(Axis::OmegaH)],
                "s/rad",
            ));
            vars.push((
                "p".into(),
                vec![lead_name, "theta", "omega"],
                vec![nt, n(Axis::ThetaH), n(Axis::OmegaH)],
                "s/rad^2",
            ));
        }
    }
    vars
}
