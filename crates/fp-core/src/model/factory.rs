//! The model factory: a validated [`Model`] from the `[model]` and `[noise]` tables of a
//! config. Each kind reads the keys one list (`accepted_keys`) names and refuses the others, so a
//! key meant for another kind never passes silently.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::config::check::{finite, fmt_vec, non_negative, positive};
use crate::config::{
    Config, DiffusionSpec, FrameKind, HipConfig, KneeConfig, ModelConfig, ModelKind, SegmentConfig,
};
use crate::error::{FpError, Result};
use crate::grid::{Dofs, Grid};
use crate::model::linear::LinearModel;
use crate::model::single_link::SingleLinkModel;
use crate::model::table::TableModel;
use crate::model::two_link::{Hip, Knee, Preset, Segment, TwoLinkModel};
use crate::model::{Model, VelDiffusion};

/// The arrays of a `table` model given directly (Python), by field name.
pub(crate) type TableSource<'a> = &'a dyn Fn(&str) -> Result<ndarray::ArrayD<f64>>;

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
        if c.damping.is_some() {
            return Err(FpError::config(
                "model.knee.damping",
                "set",
                "`flexion_damping` and `extension_damping` (N m s/rad) for this model; \
                 `model.knee.damping` is the `linear` model's",
            ));
        }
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

/// `linear` with `[model.knee]`: the knee damping rate `g_2 = g(0) + u (g(1) - g(0))` of
/// valve setting `u` (default 0.5), so the valve can be controlled on the exact-solution
/// model; at a fixed setting the model stays linear.
fn linear_knee_damping(kc: &KneeConfig, dof: usize) -> Result<f64> {
    if dof != 2 {
        return Err(FpError::config(
            "model.knee",
            "set",
            "a 2-DOF grid: the knee valve acts on the knee",
        ));
    }
    for (key, set) in [
        ("model.knee.flexion_damping", kc.flexion_damping.is_some()),
        (
            "model.knee.extension_damping",
            kc.extension_damping.is_some(),
        ),
        ("model.knee.blend_speed", kc.blend_speed.is_some()),
    ] {
        if set {
            return Err(FpError::config(
                key,
                "set",
                "only `valve` and `damping` under `[model.knee]` for `model.kind = \"linear\"`",
            ));
        }
    }
    let d = kc.damping.ok_or_else(|| {
        FpError::config(
            "model.knee.damping",
            "missing",
            "two knee damping rates >= 0 (1/s) at valve u = 0 and u = 1",
        )
    })?;
    if !(d[0].is_finite() && d[1].is_finite() && d[0] >= 0.0 && d[1] >= 0.0) {
        return Err(FpError::config(
            "model.knee.damping",
            fmt_vec(&d),
            "two knee damping rates >= 0 (1/s) at valve u = 0 and u = 1",
        ));
    }
    let u = kc.valve.unwrap_or(0.5);
    if !(0.0..=1.0).contains(&u) {
        return Err(FpError::config(
            "model.knee.valve",
            u,
            "a valve setting in [0, 1]",
        ));
    }
    Ok(d[0] + u * (d[1] - d[0]))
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

/// The `[model]` keys each kind reads (besides `kind`); a key set for another kind is
/// refused, naming it. One list, so a new key is placed once.
fn accepted_keys(kind: ModelKind) -> &'static [&'static str] {
    match kind {
        ModelKind::TwoLink => &[
            "preset",
            "body_mass",
            "height",
            "gravity",
            "thigh",
            "shank",
            "hip",
            "knee",
        ],
        ModelKind::SingleLink => &["preset", "body_mass", "height", "gravity", "thigh", "hip"],
        ModelKind::Linear => &["stiffness", "damping", "knee"],
        ModelKind::Table => &["file", "files"],
        ModelKind::Mlp => &["knee", "file", "description", "tabulate"],
    }
}

/// Refuse any `[model]` key that `m.kind` does not read.
fn check_keys(m: &ModelConfig) -> Result<()> {
    let set = [
        ("preset", m.preset.is_some()),
        ("body_mass", m.body_mass.is_some()),
        ("height", m.height.is_some()),
        ("gravity", m.gravity.is_some()),
        ("thigh", m.thigh.is_some()),
        ("shank", m.shank.is_some()),
        ("hip", m.hip.is_some()),
        ("knee", m.knee.is_some()),
        ("stiffness", m.stiffness.is_some()),
        ("damping", m.damping.is_some()),
        ("file", m.file.is_some()),
        ("files", m.files.is_some()),
        ("description", m.description.is_some()),
        ("tabulate", m.tabulate.is_some()),
    ];
    let ok = accepted_keys(m.kind);
    let kind = m.kind.name();
    for (k, is_set) in set {
        if is_set && !ok.contains(&k) {
            return Err(FpError::config(
                &format!("model.{k}"),
                "set",
                format!("`model.{k}` does not apply to `model.kind = \"{kind}\"`"),
            ));
        }
    }
    Ok(())
}

/// Preset, body mass, height and gravity of a `two_link` / `single_link` table, with the
/// defaults of [`two_link`](crate::model::two_link) (75 kg, 1.75 m, 9.81 m/s²).
fn body(m: &ModelConfig) -> Result<(Preset, f64, f64, f64)> {
    use crate::model::two_link::{DEFAULT_BODY_MASS, DEFAULT_GRAVITY, DEFAULT_HEIGHT};
    let body_mass = positive(
        "model.body_mass",
        m.body_mass.unwrap_or(DEFAULT_BODY_MASS),
        "kg",
    )?;
    let height = positive("model.height", m.height.unwrap_or(DEFAULT_HEIGHT), "m")?;
    let gravity = non_negative(
        "model.gravity",
        m.gravity.unwrap_or(DEFAULT_GRAVITY),
        "m/s^2",
    )?;
    Ok((preset(m)?, body_mass, height, gravity))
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

/// The two-link parameters of a `[model]` table (its keys checked): the preset, then the
/// keys that override it. Used for the prior of `mlp` and by the Python bindings.
pub fn two_link_parameters(m: &ModelConfig) -> Result<TwoLinkModel> {
    check_keys(m)?;
    two_link_from(m)
}

/// [`two_link_parameters`] of a table whose keys are already checked.
fn two_link_from(m: &ModelConfig) -> Result<TwoLinkModel> {
    let (preset, body_mass, height, gravity) = body(m)?;
    let mut tl = TwoLinkModel::preset(preset, body_mass, height);
    tl.gravity = gravity;
    tl.thigh = segment("model.thigh", tl.thigh, &m.thigh)?;
    tl.shank = segment("model.shank", tl.shank, &m.shank)?;
    tl.hip = hip(tl.hip, &m.hip)?;
    tl.knee = knee(tl.knee, &m.knee)?;
    Ok(tl)
}

/// The trained Neural SDE of `model.kind = "mlp"`: weights `model.file`, description
/// `model.description` (default: the weights' path with `.json`), prior from the
/// description, valve from `model.knee.valve` when set; tabulated per velocity plane
/// (4-axis grids only, checked by the caller).
fn mlp_model(c: &Config, grid: &Grid, base_dir: &Path) -> Result<Arc<dyn Model>> {
    use crate::model::mlp::{Description, NeuralSdeModel};
    let m = &c.model;
    let valve = match &m.knee {
        None => None,
        Some(k) => {
            if k.flexion_damping.is_some()
                || k.extension_damping.is_some()
                || k.blend_speed.is_some()
                || k.damping.is_some()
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
    let net: Arc<dyn Model> = match &m.tabulate {
        Some(n) => Arc::new(crate::model::tabulated::TabulatedNeuralSde::new(
            net, grid, n,
        )?),
        None => Arc::new(net),
    };
    if c.grid.frame.unwrap_or_default() == FrameKind::Moving {
        // The frame's planes change every update: a cache on the fixed grid is never hit.
        return Ok(net);
    }
    Ok(Arc::new(crate::model::cached::CachedModel::new(net, grid)?))
}

pub(crate) fn build_model(
    c: &Config,
    grid: &Grid,
    base_dir: &Path,
    tables: Option<TableSource>,
) -> Result<Arc<dyn Model>> {
    let m = &c.model;
    let dofs = grid.dofs;
    let need_dofs = |want: Dofs| -> Result<()> {
        if dofs != want {
            return Err(FpError::config(
                "model.kind",
                format!("\"{}\"", m.kind.name()),
                match want {
                    Dofs::Two => "a 4-axis grid (`grid.n` with 4 values) for this model",
                    Dofs::One => "a 2-axis grid (`grid.n = [n_theta, n_omega]`) for this model",
                },
            ));
        }
        Ok(())
    };
    check_keys(m)?;
    match m.kind {
        ModelKind::Mlp => {
            need_dofs(Dofs::Two)?;
            mlp_model(c, grid, base_dir)
        }
        ModelKind::TwoLink => {
            need_dofs(Dofs::Two)?;
            let mut tl = two_link_from(m)?;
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
            need_dofs(Dofs::One)?;
            let (preset, body_mass, height, gravity) = body(m)?;
            let tl = TwoLinkModel::preset(preset, body_mass, height);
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
            let (stiffness, mut damping) = if n == 2 {
                ([k[0], k[1]], [g[0], g[1]])
            } else {
                ([k[0], 0.0], [g[0], 0.0])
            };
            if let Some(kc) = &m.knee {
                damping[1] = linear_knee_damping(kc, n)?;
            }
            Ok(Arc::new(LinearModel {
                stiffness,
                damping,
                diffusion: d,
            }))
        }
        ModelKind::Table => {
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
