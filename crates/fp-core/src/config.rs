//! The TOML configuration (DESIGN §7): serde types, validation, and the build of a
//! [`Problem`] the solver runs. No file I/O here except the table fields a config names.
//!
//! Every error names the key (dotted path, `time.dt`), the value, and what would be
//! valid; [`locate_key`] turns the key into a byte span of the source so drivers can
//! print its line and column.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{FpError, Result};
use crate::grid::{Axis, Dofs, Grid};
use crate::model::linear::LinearModel;
use crate::model::single_link::SingleLinkModel;
use crate::model::table::TableModel;
use crate::model::two_link::{Hip, Knee, Preset, Segment, TwoLinkModel};
use crate::model::{Model, VelDiffusion};
use crate::operator::limiter::Limiter;
use crate::scheme::{SchemeParams, Splitting};

/// The whole config file.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub grid: GridConfig,
    pub model: ModelConfig,
    #[serde(default)]
    pub noise: NoiseConfig,
    pub initial: InitialConfig,
    pub time: TimeConfig,
    #[serde(default)]
    pub output: OutputConfig,
    #[serde(default)]
    pub analysis: AnalysisConfig,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// `[nh, nk, nwh, nwk]` (2 DOF) or `[ntheta, nomega]` (1 DOF).
    pub n: Vec<usize>,
    pub omega_h: Option<[f64; 2]>,
    pub omega_k: Option<[f64; 2]>,
    /// 1 DOF only.
    pub omega: Option<[f64; 2]>,
    /// Angle window `[lo, hi]` (rad) of `theta_h` (2 DOF) instead of the full circle:
    /// outflow edges, exits counted. Default: the periodic circle.
    pub theta_h: Option<[f64; 2]>,
    /// Angle window of `theta_k` (2 DOF).
    pub theta_k: Option<[f64; 2]>,
    /// Angle window of `theta` (1 DOF).
    pub theta: Option<[f64; 2]>,
    /// `"fixed"` (default: the grid is the box above) or `"moving"` (a box of `n` cells
    /// that follows the density inside that domain; [`crate::frame`]).
    pub frame: Option<FrameKind>,
    /// Moving frame: half-width of the box in standard deviations (default 5).
    pub frame_span: Option<f64>,
    /// Moving frame: steps between frame updates (default 1).
    pub frame_update_every: Option<usize>,
    /// Moving frame: shear the knee velocity so the noise is uncorrelated at the mean
    /// (default false).
    pub frame_decorrelate: Option<bool>,
    /// Moving frame: smallest cell width per axis (rad, rad/s; default 1/64 of the lab
    /// cell).
    pub frame_min_cell: Option<Vec<f64>>,
    /// Moving frame: largest cell width per axis (default the lab cell).
    pub frame_max_cell: Option<Vec<f64>>,
    /// Moving frame: cells per axis of the lab axes the marginals are written on
    /// (default `grid.n`).
    pub frame_output_n: Option<Vec<usize>>,
}

/// `grid.frame`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    #[default]
    Fixed,
    Moving,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    TwoLink,
    SingleLink,
    Linear,
    Table,
    /// A trained Neural SDE: safetensors weights + JSON description (`model.file`).
    Mlp,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SegmentConfig {
    pub mass: Option<f64>,
    pub length: Option<f64>,
    pub com: Option<f64>,
    pub inertia: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HipConfig {
    pub damping: Option<f64>,
    pub stiffness: Option<f64>,
    pub rest_angle: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KneeConfig {
    pub valve: Option<f64>,
    pub flexion_damping: Option<[f64; 2]>,
    pub extension_damping: Option<[f64; 2]>,
    pub blend_speed: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// `two_link` / `single_link`: `"adult"` (default) or `"prosthetic"`.
    pub preset: Option<String>,
    /// Body mass (kg) and height (m) for the Winter preset; defaults 75 kg, 1.75 m.
    pub body_mass: Option<f64>,
    pub height: Option<f64>,
    pub gravity: Option<f64>,
    pub thigh: Option<SegmentConfig>,
    pub shank: Option<SegmentConfig>,
    pub hip: Option<HipConfig>,
    pub knee: Option<KneeConfig>,
    /// `linear`: `[k1, k2]` (2 DOF) or `[k]` (1 DOF), 1/s².
    pub stiffness: Option<Vec<f64>>,
    /// `linear`: `[g1, g2]` or `[g]`, 1/s.
    pub damping: Option<Vec<f64>>,
    /// `table`: one `.npz` with the fields, relative to the config file.
    pub file: Option<String>,
    /// `table`: one `.npy` per field, `{ a3 = "a3.npy", ... }`.
    pub files: Option<BTreeMap<String, String>>,
    /// `mlp`: the JSON description of the weights in `model.file`; default: the weights'
    /// path with the extension `.json`.
    pub description: Option<String>,
}

#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    /// White noise: the Fokker–Planck equation.
    #[default]
    White,
    /// Exponentially correlated noise with correlation time `noise.tau_c`: the telegraph
    /// equation `tau_c p_tt + p_t = L p`.
    Colored,
}

/// `noise.diffusion`: a number (1 DOF) or the 2x2 velocity block.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum DiffusionSpec {
    Scalar(f64),
    Matrix(Vec<Vec<f64>>),
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    #[serde(default)]
    pub kind: NoiseKind,
    pub diffusion: Option<DiffusionSpec>,
    /// `[sigma_h, sigma_k]` (two_link) or `[sigma]` (single_link), N m s^(1/2).
    pub torque_std: Option<Vec<f64>>,
    /// Correlation time (s) of coloured noise (`kind = "colored"` only).
    pub tau_c: Option<f64>,
    /// `"zero"` (default) or `"consistent"`: the telegraph solve's initial rate `p_t(0)`.
    pub initial_rate: Option<crate::operator::telegraph::InitialRate>,
}

#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum InitialKind {
    #[default]
    Gaussian,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InitialConfig {
    #[serde(default)]
    pub kind: InitialKind,
    /// SI: rad and rad/s, 4 values (2 DOF) or 2 (1 DOF).
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// End time (s).
    pub t_end: f64,
    /// Step (s).
    pub dt: f64,
    /// Interval between saved frames (s); a multiple of `dt`. Default: 10 frames.
    pub save_every: Option<f64>,
    /// `"paper"` (default: the paper's scheme, reproducible) or `"high_order"`
    /// ([`crate::scheme::Scheme`]).
    #[serde(default)]
    pub scheme: crate::scheme::Scheme,
    /// `"lie"` or `"strang"`; default `"lie"` for `scheme = "paper"`, `"strang"` for
    /// `"high_order"`.
    pub splitting: Option<Splitting>,
    /// Largest advection sub-step Courant number, `(0, 1]`; default 0.8.
    pub cfl: Option<f64>,
    /// `"van_leer"` (default, the paper), `"minmod"`, `"superbee"`, `"mc"`, `"upwind"`
    /// (no correction: first order and linear, the scheme the spectral analysis assembles).
    pub limiter: Option<String>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Also store the full 4D density at every saved time.
    #[serde(default)]
    pub full_density: bool,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AnalysisConfig {
    pub limit_state: Option<LimitStateConfig>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LimitStateConfig {
    /// Safe knee band in degrees; default `[45, 65]`.
    pub band_deg: Option<[f64; 2]>,
    /// Largest acceptable probability outside the band; default 0.05.
    pub threshold: Option<f64>,
}

/// Everything a solve needs, validated.
#[derive(Clone)]
pub struct Problem {
    pub grid: Grid,
    pub model: Arc<dyn Model>,
    pub scheme: SchemeParams,
    pub initial_mean: [f64; 4],
    pub initial_std: [f64; 4],
    pub dt: f64,
    pub n_steps: usize,
    pub save_every_steps: usize,
    pub full_density: bool,
    pub limit_state: Option<LimitState>,
    /// Coloured noise: `(tau_c, initial rate)` of the telegraph equation.
    pub telegraph: Option<(f64, crate::operator::telegraph::InitialRate)>,
    /// Moving-frame settings (`grid.frame = "moving"`); `grid` is then the lab domain.
    pub frame: Option<crate::frame::FrameParams>,
    /// The config it came from.
    pub config: Config,
}

/// Limit-state settings (DESIGN §7 `[analysis.limit_state]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LimitState {
    pub band_deg: [f64; 2],
    pub threshold: f64,
}

impl Problem {
    /// The grid the solver allocates: `grid` itself, or on a moving frame the lab domain
    /// with the frame's cell counts (its position changes, its size does not).
    pub fn solver_grid(&self) -> Grid {
        match &self.frame {
            None => self.grid.clone(),
            Some(f) => {
                let mut g = self.grid.clone();
                for a in 0..4 {
                    if g.n[a] > 1 {
                        g.d[a] *= g.n[a] as f64 / f.n[a] as f64;
                        g.n[a] = f.n[a];
                    }
                }
                g
            }
        }
    }

    /// Refuse a problem whose solve would not fit in memory: the solver's grid, plus on a
    /// moving frame the lab-grid copy of the full density when it is written.
    pub fn check_memory(&self, threads: usize) -> Result<()> {
        let g = self.solver_grid();
        g.check_memory(threads)?;
        if self.frame.is_some() && self.full_density {
            let need = g.memory_bytes(threads) + 16 * self.grid.cells() as u64;
            if let Some(avail) = crate::grid::available_memory_bytes() {
                if need > avail {
                    return Err(FpError::GridTooLarge {
                        cells: self.grid.cells(),
                        bytes: need,
                        available: avail,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Config {
    /// Parse TOML text. Syntax errors, unknown keys and wrong types become
    /// [`FpError::ConfigSyntax`] with the byte span of the offending text.
    pub fn from_toml_str(src: &str) -> Result<Self> {
        toml::from_str::<Config>(src).map_err(|e| FpError::ConfigSyntax {
            message: e.message().to_string(),
            span: e.span(),
        })
    }

    /// Validate and build the problem; `base_dir` resolves relative table paths.
    pub fn build(&self, base_dir: &Path) -> Result<Problem> {
        build_problem(self, base_dir, None)
    }

    /// As [`build`](Self::build), with the fields of a `table` model given as arrays
    /// (named as in a table file) instead of files; `model.file(s)` must then be absent.
    pub fn build_with_tables(
        &self,
        base_dir: &Path,
        fields: &dyn Fn(&str) -> Result<ndarray::ArrayD<f64>>,
    ) -> Result<Problem> {
        build_problem(self, base_dir, Some(fields))
    }
}

fn finite(key: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(FpError::config(key, v, "a finite number"))
    }
}
fn positive(key: &str, v: f64, unit: &str) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(FpError::config(
            key,
            v,
            format!("a finite number > 0 ({unit})"),
        ))
    }
}
fn non_negative(key: &str, v: f64, unit: &str) -> Result<f64> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(FpError::config(
            key,
            v,
            format!("a finite number >= 0 ({unit})"),
        ))
    }
}
fn fmt_vec(v: &[f64]) -> String {
    format!("{v:?}")
}

fn build_grid(g: &GridConfig) -> Result<Grid> {
    match g.n.len() {
        4 => {
            if g.omega.is_some() {
                return Err(FpError::config(
                    "grid.omega",
                    "set",
                    "`grid.omega` is for 1-DOF grids; a 4-axis grid takes `grid.omega_h` and `grid.omega_k`",
                ));
            }
            let oh = g.omega_h.ok_or_else(|| {
                FpError::config(
                    "grid.omega_h",
                    "missing",
                    "an interval [lo, hi] in rad/s for a 4-axis grid",
                )
            })?;
            let ok = g.omega_k.ok_or_else(|| {
                FpError::config(
                    "grid.omega_k",
                    "missing",
                    "an interval [lo, hi] in rad/s for a 4-axis grid",
                )
            })?;
            if g.theta.is_some() {
                return Err(FpError::config(
                    "grid.theta",
                    "set",
                    "a 4-axis grid takes `grid.theta_h` / `grid.theta_k`, not `grid.theta`",
                ));
            }
            let mut grid = Grid::two_dof([g.n[0], g.n[1], g.n[2], g.n[3]], oh, ok)?;
            if let Some(w) = g.theta_h {
                grid = grid.with_angle_window(Axis::ThetaH, w, "grid.theta_h")?;
            }
            if let Some(w) = g.theta_k {
                grid = grid.with_angle_window(Axis::ThetaK, w, "grid.theta_k")?;
            }
            Ok(grid)
        }
        2 => {
            if g.omega_h.is_some() || g.omega_k.is_some() {
                return Err(FpError::config(
                    "grid.omega_h",
                    "set",
                    "a 2-axis (1-DOF) grid takes `grid.omega`, not `omega_h`/`omega_k`",
                ));
            }
            let o = g.omega.ok_or_else(|| {
                FpError::config(
                    "grid.omega",
                    "missing",
                    "an interval [lo, hi] in rad/s for a 2-axis grid",
                )
            })?;
            if g.theta_h.is_some() || g.theta_k.is_some() {
                return Err(FpError::config(
                    "grid.theta_h",
                    "set",
                    "a 2-axis (1-DOF) grid takes `grid.theta`, not `theta_h`/`theta_k`",
                ));
            }
            let grid = Grid::one_dof(g.n[0], g.n[1], o)?;
            match g.theta {
                Some(w) => grid.with_angle_window(Axis::ThetaH, w, "grid.theta"),
                None => Ok(grid),
            }
        }
        _ => Err(FpError::config(
            "grid.n",
            format!("{:?}", g.n),
            "4 cell counts [n_theta_h, n_theta_k, n_omega_h, n_omega_k] or 2 [n_theta, n_omega]",
        )),
    }
}

/// Validate the `grid.frame*` keys.
fn frame_params(
    g: &GridConfig,
    grid: &Grid,
    kind: ModelKind,
) -> Result<Option<crate::frame::FrameParams>> {
    let moving = g.frame.unwrap_or_default() == FrameKind::Moving;
    let set = [
        ("grid.frame_span", g.frame_span.is_some()),
        ("grid.frame_update_every", g.frame_update_every.is_some()),
        ("grid.frame_decorrelate", g.frame_decorrelate.is_some()),
        ("grid.frame_min_cell", g.frame_min_cell.is_some()),
        ("grid.frame_max_cell", g.frame_max_cell.is_some()),
        ("grid.frame_output_n", g.frame_output_n.is_some()),
    ];
    if !moving {
        if let Some((key, _)) = set.iter().find(|(_, s)| *s) {
            return Err(FpError::config(
                key,
                "set",
                "the `grid.frame_*` keys only with `grid.frame = \"moving\"`",
            ));
        }
        return Ok(None);
    }
    if kind == ModelKind::Table {
        return Err(FpError::config(
            "grid.frame",
            "\"moving\"",
            "\"fixed\" for a `table` model: its fields are tabulated on the fixed grid, \
             and a moving frame needs the drift and diffusion at any state",
        ));
    }
    let mut p = crate::frame::FrameParams::defaults(grid);
    if let Some(v) = g.frame_span {
        if !(v.is_finite() && (2.0..=20.0).contains(&v)) {
            return Err(FpError::config(
                "grid.frame_span",
                v,
                "a half-width in standard deviations in [2, 20] (5 keeps the leak near 1e-6)",
            ));
        }
        p.span = v;
    }
    if let Some(k) = g.frame_update_every {
        if k == 0 {
            return Err(FpError::config(
                "grid.frame_update_every",
                k,
                "a number of steps >= 1",
            ));
        }
        p.update_every = k;
    }
    if let Some(d) = g.frame_decorrelate {
        if d && grid.dofs == Dofs::One {
            return Err(FpError::config(
                "grid.frame_decorrelate",
                d,
                "false on a 1-DOF grid (there is one velocity, nothing to decorrelate)",
            ));
        }
        p.decorrelate = d;
    }
    let nv = if grid.dofs == Dofs::Two { 4 } else { 2 };
    let per_axis = |key: &str, v: &Vec<f64>| -> Result<[f64; 4]> {
        if v.len() != nv || !v.iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err(FpError::config(
                key,
                fmt_vec(v),
                format!("{nv} cell widths > 0 (rad, rad/s), one per axis"),
            ));
        }
        Ok(if nv == 4 {
            [v[0], v[1], v[2], v[3]]
        } else {
            [v[0], 1.0, v[1], 1.0]
        })
    };
    if let Some(v) = &g.frame_min_cell {
        p.min_cell = per_axis("grid.frame_min_cell", v)?;
    }
    if let Some(v) = &g.frame_max_cell {
        p.max_cell = per_axis("grid.frame_max_cell", v)?;
    }
    for a in 0..4 {
        if grid.n[a] > 1 && p.min_cell[a] > p.max_cell[a] {
            return Err(FpError::config(
                "grid.frame_min_cell",
                fmt_vec(&p.min_cell[..]),
                format!(
                    "widths no larger than `grid.frame_max_cell` ({})",
                    fmt_vec(&p.max_cell[..])
                ),
            ));
        }
    }
    Ok(Some(p))
}

/// The lab grid of a moving frame: the configured domain with `grid.frame_output_n`
/// cells per axis (the axes the marginals are written on).
fn output_grid(g: &GridConfig, grid: Grid) -> Result<Grid> {
    let Some(n) = &g.frame_output_n else {
        return Ok(grid);
    };
    let nv = if grid.dofs == Dofs::Two { 4 } else { 2 };
    if n.len() != nv || n.iter().any(|&v| v < 3) {
        return Err(FpError::config(
            "grid.frame_output_n",
            format!("{n:?}"),
            format!("{nv} cell counts of at least 3, one per axis"),
        ));
    }
    let mut out = grid.clone();
    let full = if nv == 4 {
        [n[0], n[1], n[2], n[3]]
    } else {
        [n[0], 1, n[1], 1]
    };
    for a in 0..4 {
        if grid.n[a] > 1 {
            let width = grid.d[a] * grid.n[a] as f64;
            out.n[a] = full[a];
            out.d[a] = width / full[a] as f64;
        }
    }
    Ok(out)
}

fn segment(key: &str, base: Segment, c: &Option<SegmentConfig>) -> Result<Segment> {
    let mut s = base;
    if let Some(c) = c {
        if let Some(v) = c.mass {
            s.mass = positive(&format!("{key}.mass"), v, "kg")?;
        }
        if let Some(v) = c.length {
            s.length = positive(&format!("{key}.length"), v, "m")?;
        }
        if let Some(v) = c.com {
            s.com = non_negative(&format!("{key}.com"), v, "m from the proximal joint")?;
        }
        if let Some(v) = c.inertia {
            s.inertia = non_negative(&format!("{key}.inertia"), v, "kg m^2 about the COM")?;
        }
    }
    Ok(s)
}

fn hip(base: Hip, c: &Option<HipConfig>) -> Result<Hip> {
    let mut h = base;
    if let Some(c) = c {
        if let Some(v) = c.damping {
            h.damping = non_negative("model.hip.damping", v, "N m s/rad")?;
        }
        if let Some(v) = c.stiffness {
            h.stiffness = non_negative("model.hip.stiffness", v, "N m/rad")?;
        }
        if let Some(v) = c.rest_angle {
            h.rest_angle = finite("model.hip.rest_angle", v)?;
        }
    }
    Ok(h)
}

fn knee(base: Knee, c: &Option<KneeConfig>) -> Result<Knee> {
    let mut k = base;
    if let Some(c) = c {
        if let Some(v) = c.valve {
            if !(0.0..=1.0).contains(&v) {
                return Err(FpError::config(
                    "model.knee.valve",
                    v,
                    "a valve setting in [0, 1]",
                ));
            }
            k.valve = v;
        }
        for (key, val, slot) in [
            (
                "model.knee.flexion_damping",
                c.flexion_damping,
                &mut k.flexion_damping,
            ),
            (
                "model.knee.extension_damping",
                c.extension_damping,
                &mut k.extension_damping,
            ),
        ] {
            if let Some(v) = val {
                if !(v[0].is_finite() && v[1].is_finite() && v[0] >= 0.0 && v[1] >= 0.0) {
                    return Err(FpError::config(
                        key,
                        fmt_vec(&v),
                        "two damping values >= 0 (N m s/rad) at valve u = 0 and u = 1",
                    ));
                }
                *slot = v;
            }
        }
        if let Some(v) = c.blend_speed {
            k.blend_speed = positive("model.knee.blend_speed", v, "rad/s")?;
        }
    }
    Ok(k)
}

fn preset(m: &ModelConfig) -> Result<Preset> {
    match m.preset.as_deref() {
        None | Some("adult") => Ok(Preset::Adult),
        Some("prosthetic") => Ok(Preset::Prosthetic),
        Some(other) => Err(FpError::config(
            "model.preset",
            format!("\"{other}\""),
            "one of \"adult\" (Winter 2009 anthropometry) or \"prosthetic\"",
        )),
    }
}

fn forbid(m: &ModelConfig, kind: &str, keys: &[(&str, bool)]) -> Result<()> {
    for (k, set) in keys {
        if *set {
            return Err(FpError::config(
                &format!("model.{k}"),
                "set",
                format!("`model.{k}` does not apply to `model.kind = \"{kind}\"`"),
            ));
        }
    }
    let _ = m;
    Ok(())
}

fn diffusion_block(key: &str, spec: &DiffusionSpec, dofs: Dofs) -> Result<VelDiffusion> {
    let bad = |v: String| {
        FpError::config(
            key,
            v,
            match dofs {
                Dofs::Two => "a symmetric positive semi-definite 2x2 matrix [[D33, D34], [D34, D44]] (rad^2/s^3)",
                Dofs::One => "a number D >= 0 (rad^2/s^3)",
            },
        )
    };
    let d = match (spec, dofs) {
        (DiffusionSpec::Scalar(v), Dofs::One) => VelDiffusion {
            d33: *v,
            d34: 0.0,
            d44: 0.0,
        },
        (DiffusionSpec::Matrix(m), Dofs::One) if m.len() == 1 && m[0].len() == 1 => VelDiffusion {
            d33: m[0][0],
            d34: 0.0,
            d44: 0.0,
        },
        (DiffusionSpec::Matrix(m), Dofs::Two) if m.len() == 2 && m.iter().all(|r| r.len() == 2) => {
            if m[0][1] != m[1][0] {
                return Err(bad(format!("{m:?}")));
            }
            VelDiffusion {
                d33: m[0][0],
                d34: m[0][1],
                d44: m[1][1],
            }
        }
        (s, _) => return Err(bad(format!("{s:?}"))),
    };
    let ok = [d.d33, d.d34, d.d44].iter().all(|v| v.is_finite())
        && d.d33 >= 0.0
        && d.d44 >= 0.0
        && d.d34 * d.d34 <= d.d33 * d.d44;
    if !ok {
        return Err(bad(format!("{spec:?}")));
    }
    Ok(d)
}

/// The two-link parameters of a `[model]` table: the preset, then the keys that override
/// it. Shared by `two_link` and by the prior of `mlp`.
pub fn two_link_parameters(m: &ModelConfig) -> Result<TwoLinkModel> {
    let body_mass = positive("model.body_mass", m.body_mass.unwrap_or(75.0), "kg")?;
    let height = positive("model.height", m.height.unwrap_or(1.75), "m")?;
    let gravity = non_negative("model.gravity", m.gravity.unwrap_or(9.81), "m/s^2")?;
    let mut tl = TwoLinkModel::preset(preset(m)?, body_mass, height);
    tl.gravity = gravity;
    tl.thigh = segment("model.thigh", tl.thigh, &m.thigh)?;
    tl.shank = segment("model.shank", tl.shank, &m.shank)?;
    tl.hip = hip(tl.hip, &m.hip)?;
    tl.knee = knee(tl.knee, &m.knee)?;
    Ok(tl)
}

/// The trained Neural SDE of `model.kind = "mlp"`: weights `model.file`, description
/// `model.description` (default: the weights' path with `.json`), prior from the
/// description, valve from `model.knee.valve` when set; tabulated per velocity plane.
fn mlp_model(c: &Config, grid: &Grid, base_dir: &Path) -> Result<Arc<dyn Model>> {
    use crate::model::mlp::{Description, NeuralSdeModel};
    let m = &c.model;
    if grid.dofs != Dofs::Two {
        return Err(FpError::config(
            "model.kind",
            "\"mlp\"",
            "a 4-axis grid (`grid.n` with 4 values) for this model",
        ));
    }
    forbid(
        m,
        "mlp",
        &[
            ("preset", m.preset.is_some()),
            ("body_mass", m.body_mass.is_some()),
            ("height", m.height.is_some()),
            ("gravity", m.gravity.is_some()),
            ("thigh", m.thigh.is_some()),
            ("shank", m.shank.is_some()),
            ("hip", m.hip.is_some()),
            ("stiffness", m.stiffness.is_some()),
            ("damping", m.damping.is_some()),
            ("files", m.files.is_some()),
        ],
    )?;
    let valve = match &m.knee {
        None => None,
        Some(k) => {
            if k.flexion_damping.is_some()
                || k.extension_damping.is_some()
                || k.blend_speed.is_some()
            {
                return Err(FpError::config(
                    "model.knee",
                    "damping keys",
                    "only `model.knee.valve` for `mlp` (the prior's knee comes from the description)",
                ));
            }
            match k.valve {
                Some(u) if !(u.is_finite() && (0.0..=1.0).contains(&u)) => {
                    return Err(FpError::config(
                        "model.knee.valve",
                        u,
                        "a valve setting in [0, 1]",
                    ))
                }
                v => v,
            }
        }
    };
    if c.noise.diffusion.is_some() || c.noise.torque_std.is_some() {
        return Err(FpError::config(
            "noise.diffusion",
            "set",
            "an `mlp` model carries its diffusion network in the weights file",
        ));
    }
    let weights = base_dir.join(m.file.as_ref().ok_or_else(|| {
        FpError::config(
            "model.file",
            "missing",
            "the safetensors weights of the trained model",
        )
    })?);
    let desc_path = match &m.description {
        Some(d) => base_dir.join(d),
        None => weights.with_extension("json"),
    };
    let text = std::fs::read_to_string(&desc_path).map_err(|e| FpError::TableFile {
        path: desc_path.display().to_string(),
        detail: format!("cannot read the model description: {e}"),
    })?;
    let desc: Description = serde_json::from_str(&text).map_err(|e| FpError::TableFile {
        path: desc_path.display().to_string(),
        detail: format!("invalid model description: {e}"),
    })?;
    let prior_cfg: ModelConfig =
        serde_json::from_value(desc.prior.clone()).map_err(|e| FpError::TableFile {
            path: desc_path.display().to_string(),
            detail: format!("invalid `prior` (a two_link [model] table): {e}"),
        })?;
    if prior_cfg.kind != ModelKind::TwoLink {
        return Err(FpError::TableFile {
            path: desc_path.display().to_string(),
            detail: "`prior.kind` must be \"two_link\"".into(),
        });
    }
    let prior = two_link_parameters(&prior_cfg)?;
    let net = NeuralSdeModel::load(&weights, prior, &desc, valve)?;
    if c.grid.frame.unwrap_or_default() == FrameKind::Moving {
        // The frame's planes change every update: a cache on the fixed grid is never hit.
        return Ok(Arc::new(net));
    }
    Ok(Arc::new(crate::model::cached::CachedModel::new(
        Arc::new(net),
        grid,
    )?))
}

fn build_model(
    c: &Config,
    grid: &Grid,
    base_dir: &Path,
    tables: Option<TableSource>,
) -> Result<Arc<dyn Model>> {
    let m = &c.model;
    let dofs = grid.dofs;
    let need_dofs = |want: Dofs, kind: &str| -> Result<()> {
        if dofs != want {
            return Err(FpError::config(
                "model.kind",
                format!("\"{kind}\""),
                match want {
                    Dofs::Two => "a 4-axis grid (`grid.n` with 4 values) for this model",
                    Dofs::One => "a 2-axis grid (`grid.n = [n_theta, n_omega]`) for this model",
                },
            ));
        }
        Ok(())
    };
    let body_mass = positive("model.body_mass", m.body_mass.unwrap_or(75.0), "kg")?;
    let height = positive("model.height", m.height.unwrap_or(1.75), "m")?;
    let gravity = non_negative("model.gravity", m.gravity.unwrap_or(9.81), "m/s^2")?;
    match m.kind {
        ModelKind::Mlp => mlp_model(c, grid, base_dir),
        ModelKind::TwoLink => {
            need_dofs(Dofs::Two, "two_link")?;
            forbid(
                m,
                "two_link",
                &[
                    ("stiffness", m.stiffness.is_some()),
                    ("damping", m.damping.is_some()),
                    ("file", m.file.is_some()),
                    ("files", m.files.is_some()),
                    ("description", m.description.is_some()),
                ],
            )?;
            let mut tl = two_link_parameters(m)?;
            if c.noise.diffusion.is_some() {
                return Err(FpError::config(
                    "noise.diffusion",
                    "set",
                    "`two_link` takes its noise as generalized torques: `noise.torque_std = [sigma_h, sigma_k]`",
                ));
            }
            if let Some(s) = &c.noise.torque_std {
                if s.len() != 2 || !s.iter().all(|v| v.is_finite() && *v >= 0.0) {
                    return Err(FpError::config(
                        "noise.torque_std",
                        fmt_vec(s),
                        "[sigma_h, sigma_k], each >= 0 (N m s^(1/2))",
                    ));
                }
                tl.torque_std = [s[0], s[1]];
            }
            Ok(Arc::new(tl))
        }
        ModelKind::SingleLink => {
            need_dofs(Dofs::One, "single_link")?;
            forbid(
                m,
                "single_link",
                &[
                    ("shank", m.shank.is_some()),
                    ("knee", m.knee.is_some()),
                    ("stiffness", m.stiffness.is_some()),
                    ("damping", m.damping.is_some()),
                    ("file", m.file.is_some()),
                    ("files", m.files.is_some()),
                    ("description", m.description.is_some()),
                ],
            )?;
            let tl = TwoLinkModel::preset(preset(m)?, body_mass, height);
            let mut sl = SingleLinkModel {
                gravity,
                thigh: segment("model.thigh", tl.thigh, &m.thigh)?,
                hip: hip(tl.hip, &m.hip)?,
                torque_std: 1.0,
            };
            if c.noise.diffusion.is_some() {
                return Err(FpError::config(
                    "noise.diffusion",
                    "set",
                    "`single_link` takes `noise.torque_std = [sigma]`",
                ));
            }
            if let Some(s) = &c.noise.torque_std {
                if s.len() != 1 || !(s[0].is_finite() && s[0] >= 0.0) {
                    return Err(FpError::config(
                        "noise.torque_std",
                        fmt_vec(s),
                        "[sigma] with sigma >= 0 (N m s^(1/2))",
                    ));
                }
                sl.torque_std = s[0];
            }
            Ok(Arc::new(sl))
        }
        ModelKind::Linear => {
            forbid(
                m,
                "linear",
                &[
                    ("preset", m.preset.is_some()),
                    ("thigh", m.thigh.is_some()),
                    ("shank", m.shank.is_some()),
                    ("hip", m.hip.is_some()),
                    ("knee", m.knee.is_some()),
                    ("file", m.file.is_some()),
                    ("files", m.files.is_some()),
                    ("description", m.description.is_some()),
                ],
            )?;
            let n = if dofs == Dofs::Two { 2 } else { 1 };
            let vec_of = |key: &str, v: &Option<Vec<f64>>| -> Result<Vec<f64>> {
                let v = v
                    .clone()
                    .ok_or_else(|| FpError::config(key, "missing", format!("{n} values >= 0")))?;
                if v.len() != n || !v.iter().all(|x| x.is_finite() && *x >= 0.0) {
                    return Err(FpError::config(
                        key,
                        fmt_vec(&v),
                        format!("{n} finite values >= 0"),
                    ));
                }
                Ok(v)
            };
            let k = vec_of("model.stiffness", &m.stiffness)?;
            let g = vec_of("model.damping", &m.damping)?;
            if c.noise.torque_std.is_some() {
                return Err(FpError::config(
                    "noise.torque_std",
                    "set",
                    "`linear` takes `noise.diffusion`",
                ));
            }
            let spec = c.noise.diffusion.as_ref().ok_or_else(|| {
                FpError::config(
                    "noise.diffusion",
                    "missing",
                    "the velocity diffusion block for `model.kind = \"linear\"`",
                )
            })?;
            let d = diffusion_block("noise.diffusion", spec, dofs)?;
            let (stiffness, damping) = if n == 2 {
                ([k[0], k[1]], [g[0], g[1]])
            } else {
                ([k[0], 0.0], [g[0], 0.0])
            };
            Ok(Arc::new(LinearModel {
                stiffness,
                damping,
                diffusion: d,
            }))
        }
        ModelKind::Table => {
            forbid(
                m,
                "table",
                &[
                    ("preset", m.preset.is_some()),
                    ("thigh", m.thigh.is_some()),
                    ("shank", m.shank.is_some()),
                    ("hip", m.hip.is_some()),
                    ("knee", m.knee.is_some()),
                    ("stiffness", m.stiffness.is_some()),
                    ("damping", m.damping.is_some()),
                    ("description", m.description.is_some()),
                ],
            )?;
            if c.noise.diffusion.is_some() || c.noise.torque_std.is_some() {
                return Err(FpError::config(
                    "noise.diffusion",
                    "set",
                    "a `table` model carries its diffusion fields in the table file",
                ));
            }
            if let Some(get) = tables {
                if m.file.is_some() || m.files.is_some() {
                    return Err(FpError::config(
                        "model.file",
                        "set",
                        "no `model.file(s)` when the table arrays are passed directly",
                    ));
                }
                return Ok(Arc::new(TableModel::from_fields(grid, get)?));
            }
            match (&m.file, &m.files) {
                (Some(f), None) => Ok(Arc::new(TableModel::from_npz(grid, &base_dir.join(f))?)),
                (None, Some(files)) => {
                    let files: BTreeMap<String, PathBuf> = files.iter().map(|(k, v)| (k.clone(), base_dir.join(v))).collect();
                    Ok(Arc::new(TableModel::from_npy_files(grid, &|name| files.get(name).cloned())?))
                }
                _ => Err(FpError::config(
                    "model.file",
                    "missing",
                    "exactly one of `model.file = \"fields.npz\"` or `model.files = { a3 = \"a3.npy\", ... }`",
                )),
            }
        }
    }
}

type TableSource<'a> = &'a dyn Fn(&str) -> Result<ndarray::ArrayD<f64>>;

fn build_problem(c: &Config, base_dir: &Path, tables: Option<TableSource>) -> Result<Problem> {
    let grid = build_grid(&c.grid)?;
    if tables.is_some() && c.model.kind != ModelKind::Table {
        return Err(FpError::config(
            "model.kind",
            format!("{:?}", c.model.kind),
            "`table` when table arrays are passed",
        ));
    }
    let model = build_model(c, &grid, base_dir, tables)?;
    let nv = if grid.dofs == Dofs::Two { 4 } else { 2 };
    let expand = |v: &[f64]| -> [f64; 4] {
        if nv == 4 {
            [v[0], v[1], v[2], v[3]]
        } else {
            [v[0], 0.0, v[1], 0.0]
        }
    };
    let ic = &c.initial;
    if ic.mean.len() != nv || !ic.mean.iter().all(|v| v.is_finite()) {
        return Err(FpError::config(
            "initial.mean",
            fmt_vec(&ic.mean),
            format!("{nv} finite values (rad, rad/s)"),
        ));
    }
    if ic.std.len() != nv || !ic.std.iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(FpError::config(
            "initial.std",
            fmt_vec(&ic.std),
            format!("{nv} values > 0 (rad, rad/s)"),
        ));
    }
    let mean = expand(&ic.mean);
    let std = expand(&ic.std);
    for (a, key) in [(2usize, "omega_h"), (3, "omega_k")] {
        if grid.n[a] > 1 {
            let ax = if a == 2 {
                crate::grid::Axis::OmegaH
            } else {
                crate::grid::Axis::OmegaK
            };
            let (lo, hi) = (grid.lo[a], grid.hi(ax));
            if mean[a] - 3.0 * std[a] < lo || mean[a] + 3.0 * std[a] > hi {
                return Err(FpError::config(
                    "initial.mean",
                    fmt_vec(&ic.mean),
                    format!(
                        "the initial Gaussian to lie inside the velocity domain: mean +- 3 std along {key} is \
                         [{:.3}, {:.3}] but `grid.{}` is [{lo}, {hi}]",
                        mean[a] - 3.0 * std[a],
                        mean[a] + 3.0 * std[a],
                        if nv == 4 { key } else { "omega" }
                    ),
                ));
            }
        }
    }
    let t = &c.time;
    let dt = positive("time.dt", t.dt, "s")?;
    let t_end = positive("time.t_end", t.t_end, "s")?;
    let n_steps = (t_end / dt).round() as usize;
    if n_steps == 0 || ((n_steps as f64) * dt - t_end).abs() > 1e-9 * t_end.max(1.0) {
        return Err(FpError::config(
            "time.t_end",
            t_end,
            format!(
                "a whole multiple of `time.dt` = {dt} (nearest: {})",
                (n_steps.max(1) as f64) * dt
            ),
        ));
    }
    let save_every_steps = match t.save_every {
        None => (n_steps / 10).max(1),
        Some(s) => {
            let s = positive("time.save_every", s, "s")?;
            let k = (s / dt).round() as usize;
            if k == 0 || ((k as f64) * dt - s).abs() > 1e-9 * s.max(1.0) {
                return Err(FpError::config(
                    "time.save_every",
                    s,
                    format!("a whole multiple of `time.dt` = {dt} (s)"),
                ));
            }
            k
        }
    };
    let cfl_max = t.cfl.unwrap_or(0.8);
    if !(cfl_max > 0.0 && cfl_max <= 1.0) {
        return Err(FpError::config(
            "time.cfl",
            cfl_max,
            "a Courant limit in (0, 1]",
        ));
    }
    let limiter = match t.limiter.as_deref() {
        None | Some("van_leer") => Limiter::VanLeer,
        Some("minmod") => Limiter::Minmod,
        Some("superbee") => Limiter::Superbee,
        Some("mc") => Limiter::Mc,
        Some("upwind") => Limiter::Upwind,
        Some(o) => {
            return Err(FpError::config(
                "time.limiter",
                format!("\"{o}\""),
                "one of \"van_leer\", \"minmod\", \"superbee\", \"mc\", \"upwind\"",
            ))
        }
    };
    let limit_state = match &c.analysis.limit_state {
        None => None,
        Some(ls) => {
            let band = ls.band_deg.unwrap_or([45.0, 65.0]);
            if !(band[0].is_finite() && band[1].is_finite() && band[0] < band[1]) {
                return Err(FpError::config(
                    "analysis.limit_state.band_deg",
                    fmt_vec(&band),
                    "[lo, hi] in degrees with lo < hi",
                ));
            }
            let thr = ls.threshold.unwrap_or(0.05);
            if !(thr > 0.0 && thr < 1.0) {
                return Err(FpError::config(
                    "analysis.limit_state.threshold",
                    thr,
                    "a probability in (0, 1)",
                ));
            }
            if grid.dofs != Dofs::Two {
                return Err(FpError::config(
                    "analysis.limit_state",
                    "set",
                    "the knee limit state needs a 2-DOF (4-axis) grid",
                ));
            }
            Some(LimitState {
                band_deg: band,
                threshold: thr,
            })
        }
    };
    let telegraph = match c.noise.kind {
        NoiseKind::White => {
            if c.noise.tau_c.is_some() || c.noise.initial_rate.is_some() {
                return Err(FpError::config(
                    "noise.tau_c",
                    "set",
                    "`noise.tau_c` / `noise.initial_rate` only with `noise.kind = \"colored\"`",
                ));
            }
            None
        }
        NoiseKind::Colored => {
            let tau = c.noise.tau_c.ok_or_else(|| {
                FpError::config(
                    "noise.tau_c",
                    "missing",
                    "the noise correlation time in s (> 0) for `noise.kind = \"colored\"`",
                )
            })?;
            let tau = positive("noise.tau_c", tau, "s")?;
            Some((tau, c.noise.initial_rate.unwrap_or_default()))
        }
    };
    let frame = frame_params(&c.grid, &grid, c.model.kind)?;
    let grid = if frame.is_some() {
        output_grid(&c.grid, grid)?
    } else {
        grid
    };
    Ok(Problem {
        frame,
        telegraph,
        grid,
        model,
        scheme: SchemeParams {
            scheme: t.scheme,
            splitting: t.splitting.unwrap_or(match t.scheme {
                crate::scheme::Scheme::Paper => Splitting::Lie,
                crate::scheme::Scheme::HighOrder => Splitting::Strang,
            }),
            cfl_max,
            limiter,
            cross: crate::scheme::CrossScheme::Diagonal,
        },
        initial_mean: mean,
        initial_std: std,
        dt,
        n_steps,
        save_every_steps,
        full_density: c.output.full_density,
        limit_state,
        config: c.clone(),
    })
}

/// Byte span of the value of dotted `key` (`time.dt`, `model.knee.valve`) in `src`, or of
/// the closest existing parent table when the key itself is absent.
pub fn locate_key(src: &str, key: &str) -> Option<std::ops::Range<usize>> {
    let doc = toml::de::DeTable::parse(src).ok()?;
    let mut table = doc.get_ref();
    let mut best: Option<std::ops::Range<usize>> = None;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let Some((k, v)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == *part) else {
            return best;
        };
        let span = if i + 1 == parts.len() {
            v.span()
        } else {
            k.span()
        };
        best = Some(span);
        match v.get_ref() {
            toml::de::DeValue::Table(t) if i + 1 < parts.len() => table = t,
            _ => return best,
        }
    }
    best
}

/// 1-based line and column of byte `offset` in `src`.
pub fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let before = &src[..offset.min(src.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rsplit('\n')
        .next()
        .map(|s| s.chars().count())
        .unwrap_or(0)
        + 1;
    (line, col)
}

/// Dotted key whose value contains byte `offset` of `src` (the innermost one), if any.
pub fn key_at(src: &str, offset: usize) -> Option<String> {
    fn walk(
        t: &toml::de::DeTable,
        prefix: &str,
        offset: usize,
        best: &mut Option<(String, usize)>,
    ) {
        for (k, v) in t.iter() {
            let path = if prefix.is_empty() {
                k.get_ref().to_string()
            } else {
                format!("{prefix}.{}", k.get_ref())
            };
            let span = v.span();
            let kspan = k.span();
            let hit = (span.start <= offset && offset < span.end.max(span.start + 1))
                || (kspan.start <= offset && offset < kspan.end);
            if hit {
                let len = span.end - span.start;
                if best.as_ref().is_none_or(|(_, l)| len <= *l) {
                    *best = Some((path.clone(), len));
                }
            }
            if let toml::de::DeValue::Table(inner) = v.get_ref() {
                walk(inner, &path, offset, best);
            }
        }
    }
    let doc = toml::de::DeTable::parse(src).ok()?;
    let mut best = None;
    walk(doc.get_ref(), "", offset, &mut best);
    best.map(|(k, _)| k)
}
