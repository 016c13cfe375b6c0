//! The TOML configuration: the serde schema (every table `deny_unknown_fields`, so a
//! misspelt key is refused by construction) and its parse. Building a runnable
//! [`Problem`](crate::problem::Problem) from it is [`crate::problem`]'s job, the model
//! factory is [`crate::model::factory`]; keys and defaults are documented in
//! the README ("Configs") and `docs/outputs.md`.
//!
//! Every error names the key (dotted path, `time.dt`), the value, and what would be
//! valid; [`span::locate_key`] turns the key into a byte span of the source so drivers can
//! print its line and column.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{FpError, Result};
use crate::scheme::Splitting;

pub(crate) mod check;
pub mod span;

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
    /// Risk-optimal valve control (`fpgait control`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<ControlConfig>,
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

impl ModelKind {
    /// The name a config spells (`model.kind = "two_link"`), for messages.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::TwoLink => "two_link",
            ModelKind::SingleLink => "single_link",
            ModelKind::Linear => "linear",
            ModelKind::Table => "table",
            ModelKind::Mlp => "mlp",
        }
    }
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
    /// `linear` only: the knee damping rate `g_2` (1/s) at `u = 0` and `u = 1`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping: Option<[f64; 2]>,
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
    /// `mlp`: tabulate the networks on this many nodes per axis over the grid's box and
    /// interpolate multilinearly ([`crate::model::tabulated`]); default: exact evaluation.
    pub tabulate: Option<Vec<usize>>,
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
    /// Write a checkpoint of `fpgait solve` every so many steps (an integer) or so much
    /// wall time (`"600 s"`, `"10 min"`, `"2 h"`); `fpgait solve --resume` goes on from
    /// the last one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<CheckpointEvery>,
}

/// How often a solve writes a checkpoint (`output.checkpoint_every`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CheckpointEvery {
    Steps(usize),
    Seconds(f64),
}

const CHECKPOINT_EVERY: &str =
    "a number of steps (e.g. 500) or a wall time (e.g. \"600 s\", \"10 min\", \"2 h\")";

impl CheckpointEvery {
    /// Parse a wall time `"<number> <unit>"`, unit `s`, `min` or `h`.
    pub fn parse_time(s: &str) -> Option<Self> {
        let t = s.trim();
        let split = t.find(|c: char| c.is_alphabetic())?;
        let (num, unit) = t.split_at(split);
        let v: f64 = num.trim().parse().ok()?;
        let factor = match unit.trim() {
            "s" => 1.0,
            "min" => 60.0,
            "h" => 3600.0,
            _ => return None,
        };
        (v.is_finite() && v > 0.0).then_some(CheckpointEvery::Seconds(v * factor))
    }
}

impl Serialize for CheckpointEvery {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            CheckpointEvery::Steps(n) => s.serialize_u64(*n as u64),
            CheckpointEvery::Seconds(v) => s.serialize_str(&format!("{v} s")),
        }
    }
}

impl<'de> Deserialize<'de> for CheckpointEvery {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = CheckpointEvery;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(CHECKPOINT_EVERY)
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<Self::Value, E> {
                if v >= 1 {
                    Ok(CheckpointEvery::Steps(v as usize))
                } else {
                    Err(E::custom(format!(
                        "{v}: expected {CHECKPOINT_EVERY}, at least 1 step"
                    )))
                }
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<Self::Value, E> {
                self.visit_i64(v.min(i64::MAX as u64) as i64)
            }
            fn visit_str<E: serde::de::Error>(
                self,
                v: &str,
            ) -> std::result::Result<Self::Value, E> {
                CheckpointEvery::parse_time(v)
                    .ok_or_else(|| E::custom(format!("\"{v}\": expected {CHECKPOINT_EVERY}")))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AnalysisConfig {
    pub limit_state: Option<LimitStateConfig>,
    pub first_passage: Option<FirstPassageConfig>,
}

/// `[control]` of a config.
#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// `"feedback"` (default: `u(t, x)` on the grid) or `"schedule"` (`u(t)`).
    pub kind: Option<String>,
    /// The admissible valve settings in `[0, 1]` (default five: 0, 0.25, 0.5, 0.75, 1).
    pub values: Option<Vec<f64>>,
    /// Or an interval `[a, b]` sampled at `points` settings (default 11).
    pub interval: Option<[f64; 2]>,
    pub points: Option<usize>,
    /// Weight of the effort `E[(1/T) int u^2 dt]` in the cost (default 0).
    pub effort: Option<f64>,
    /// Schedule only: weight of `sum_k (u_k - u_{k-1})^2` (default 0).
    pub rate: Option<f64>,
    /// Schedule only: number of constant phases over the swing (default 8).
    pub phases: Option<usize>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FirstPassageConfig {
    /// Knee levels (deg) of the maximum-knee distribution `P(max theta_k <= L)`, one
    /// barrier solve each.
    pub levels_deg: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LimitStateConfig {
    /// Safe knee band in degrees; default `[45, 65]`.
    pub band_deg: Option<[f64; 2]>,
    /// Largest acceptable probability outside the band; default 0.05.
    pub threshold: Option<f64>,
    /// `"at_peak_median"` (default: at the time of the largest knee median) or
    /// `"over_swing"` (the maximum knee angle over the whole swing).
    pub definition: Option<String>,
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
}
