//! The summary of an ensemble (`summary.json` of `fpgait mc`): moments, histogram
//! quantiles, the limit state at `t*` and the maximum-knee distribution over the swing.

use serde::Serialize;

use crate::problem::Problem;

use super::McResult;

/// Distribution of the per-path maximum knee angle and the probability that it leaves
/// the safe band (paper Fig. 8).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MaxKneeResult {
    /// Quantiles of `max_t theta_k` over paths (deg).
    pub p05_deg: f64,
    pub p50_deg: f64,
    pub p95_deg: f64,
    pub mean_deg: f64,
    pub band_deg: [f64; 2],
    /// `P(max_t theta_k outside band)`, with its binomial standard error.
    pub probability_outside: f64,
    pub standard_error: f64,
    pub threshold: f64,
    pub reached: bool,
    /// The time-step bias bound of `probability_outside` from the step control.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bias: Option<f64>,
}

impl MaxKneeResult {
    /// The verdict line over the whole swing ([`crate::problem::verdict_line`]).
    pub fn verdict(&self) -> String {
        crate::problem::verdict_line(
            self.reached,
            &format!(
                "max knee outside {}-{} deg",
                self.band_deg[0], self.band_deg[1]
            ),
            &match self.bias {
                None => format!(
                    "{:.4} +- {:.4}",
                    self.probability_outside, self.standard_error
                ),
                Some(b) => format!(
                    "{:.4} +- {:.4} (step bias <= {:.4})",
                    self.probability_outside, self.standard_error, b
                ),
            },
            self.threshold,
        )
    }
}

/// `summary.json` of `fpgait mc` (the keys of the solver's summary where they apply).
#[derive(Debug, Clone, Serialize)]
pub struct McSummary {
    pub version: String,
    pub model: String,
    /// As in the solver's summary: the model's tabulation, when tabulated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_tabulation: Option<crate::model::tabulated::TabulationReport>,
    pub method: &'static str,
    /// `em` or `weak2`.
    pub scheme: super::McScheme,
    /// Monte Carlo steps per solver step (`dt` below is the solver's `dt / substeps`).
    pub substeps: usize,
    /// Whether the exit-time (crossing) correction was on.
    pub crossing_correction: bool,
    pub paths: usize,
    pub seed: u64,
    pub dt: f64,
    pub times: Vec<f64>,
    pub moments: crate::run::Moments,
    pub quantiles: std::collections::BTreeMap<String, crate::run::Band>,
    /// Fraction of paths that have left an angle window by each saved time.
    pub exit_fraction: Vec<f64>,
    pub limit_state: Option<crate::run::LimitStateResult>,
    pub max_knee: Option<MaxKneeResult>,
    pub timing: McTiming,
    pub threads: usize,
    /// Closed loop: the control directory whose policy the valve followed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
    /// Automatic step control: the levels tried and the bias bounds of the result.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_control: Option<super::StepControl>,
}

#[derive(Debug, Clone, Serialize)]
pub struct McTiming {
    pub wall_s: f64,
    pub paths_per_s: f64,
    pub path_steps_per_s: f64,
}

/// Quantile of a sample (linear interpolation between order statistics).
pub fn sample_quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q * (sorted.len() - 1) as f64;
    let i = x.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + (x - i as f64) * (sorted[j] - sorted[i])
}

/// The summary of an ensemble: moments, histogram quantiles, the limit state from the
/// knee histogram at `t*` (the time of the largest knee median), and the maximum-knee
/// distribution.
pub fn summarize(problem: &Problem, r: &McResult) -> McSummary {
    use crate::grid::Dofs;
    let grid = &problem.grid;
    let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
    let marg: Vec<[Vec<f64>; 4]> = (0..r.frames.len()).map(|k| r.marginals(grid, k)).collect();
    let series = |i: usize, axis: usize| -> Vec<(Vec<f64>, f64, f64)> {
        marg.iter()
            .map(|m| (m[i].clone(), grid.lo[axis], grid.d[axis]))
            .collect()
    };
    let (marg_h, marg_k) = (series(1, 0), series(2, 1));
    let quantiles = crate::run::angle_quantiles(grid.dofs, &marg_h, &marg_k);
    let exit_fraction: Vec<f64> = r
        .frames
        .iter()
        .map(|f| 1.0 - f.alive as f64 / r.paths as f64)
        .collect();
    let (limit_state, max_knee) = match (&problem.limit_state, grid.dofs) {
        (Some(ls), Dofs::Two) => {
            // Paths that left a window count as outside the band.
            let res = crate::run::limit_state(
                ls,
                &times,
                &marg_k,
                &exit_fraction,
                &quantiles["theta_k_deg"],
            );
            let mut s = r.functionals.theta_k_max.clone();
            s.sort_by(f64::total_cmp);
            let (a, b) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
            let out = r
                .functionals
                .theta_k_max
                .iter()
                .zip(&r.functionals.exit_time)
                .filter(|(m, e)| **m < a || **m > b || !e.is_nan())
                .count() as f64
                / r.paths as f64;
            let mean = s.iter().sum::<f64>() / s.len() as f64;
            let mk = MaxKneeResult {
                p05_deg: sample_quantile(&s, 0.05).to_degrees(),
                p50_deg: sample_quantile(&s, 0.5).to_degrees(),
                p95_deg: sample_quantile(&s, 0.95).to_degrees(),
                mean_deg: mean.to_degrees(),
                band_deg: ls.band_deg,
                probability_outside: out,
                standard_error: (out * (1.0 - out) / r.paths as f64).sqrt(),
                threshold: ls.threshold,
                reached: out > ls.threshold,
                bias: None,
            };
            (Some(res), Some(mk))
        }
        _ => (None, None),
    };
    McSummary {
        version: crate::VERSION.to_string(),
        model: problem.model.name().to_string(),
        model_tabulation: problem.model.tabulation(),
        method: r.options.scheme.method(),
        scheme: r.options.scheme,
        substeps: r.options.substeps,
        crossing_correction: r.options.crossing,
        paths: r.paths,
        seed: r.seed,
        dt: r.dt,
        times,
        moments: crate::run::Moments {
            mean: r.frames.iter().map(|f| f.mean).collect(),
            cov: r.frames.iter().map(|f| f.cov).collect(),
        },
        quantiles,
        exit_fraction,
        limit_state,
        max_knee,
        timing: McTiming {
            wall_s: r.wall_s,
            paths_per_s: r.paths_per_s(),
            path_steps_per_s: r.paths_per_s()
                * (problem.n_steps as f64 * problem.dt / r.dt).round(),
        },
        threads: r.threads,
        policy: None,
        step_control: None,
    }
}
