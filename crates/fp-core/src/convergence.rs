//! Convergence study: one config solved at a ladder of resolutions and time steps, with the
//! error of the final mean and covariance against the exact Gaussian solution (linear
//! model, docs/method.md, "Exact answers") or against the finest run (any other model), and
//! the observed orders. Driven by `fpgait converge` and `fpgait.converge` in Python.

use std::path::Path;

use serde::Serialize;

use crate::config::{Config, ModelKind};
use crate::error::{FpError, Result};
use crate::exact::linear_moments;
use crate::grid::Dofs;
use crate::model::Model;
use crate::scheme::{Scheme, Splitting};

/// One solve of the study.
#[derive(Debug, Clone, Serialize)]
pub struct ConvergenceRow {
    pub scheme: Scheme,
    pub splitting: Splitting,
    /// Cells per axis (every active axis gets this many).
    pub cells: usize,
    pub dt: f64,
    /// Largest relative error of the variances of the active axes at `t_end`.
    pub variance_error: f64,
    /// Largest absolute error of the means of the active axes (rad, rad/s).
    pub mean_error: f64,
    /// Largest error of the covariance matrix relative to its largest diagonal entry.
    pub covariance_error: f64,
    pub wall_s: f64,
    pub steps: usize,
    pub min_density: f64,
    pub max_mass_error: f64,
}

/// Observed order between two rows: `log(e1 / e2) / log(h1 / h2)`.
#[derive(Debug, Clone, Serialize)]
pub struct ObservedOrder {
    pub scheme: Scheme,
    /// `"space"` (cells refined at fixed `dt`) or `"time"` (`dt` refined at fixed cells).
    pub kind: String,
    pub from: (usize, f64),
    pub to: (usize, f64),
    pub variance_order: f64,
}

/// Result of [`convergence_study`].
#[derive(Debug, Clone, Serialize)]
pub struct ConvergenceReport {
    /// `"exact"` (linear model) or `"finest"` (the finest run of the last scheme).
    pub reference: String,
    pub t_end: f64,
    pub rows: Vec<ConvergenceRow>,
    pub orders: Vec<ObservedOrder>,
}

/// Run `config` at every combination of `schemes`, `cells` and `dts` (keeping its
/// splitting if set, else each scheme's default), on `pool` when given. `on_run` is
/// told each run before it starts (progress).
pub fn convergence_study(
    config: &Config,
    base_dir: &Path,
    schemes: &[Scheme],
    cells: &[usize],
    dts: &[f64],
    pool: Option<&rayon::ThreadPool>,
    on_run: &mut dyn FnMut(Scheme, usize, f64),
) -> Result<ConvergenceReport> {
    if cells.is_empty() || dts.is_empty() || schemes.is_empty() {
        return Err(FpError::config(
            "converge",
            "empty ladder",
            "at least one scheme, one cell count and one dt",
        ));
    }
    let base = config.build(base_dir)?;
    let t_end = config.time.t_end;
    let active: Vec<usize> = (0..4).filter(|&a| base.grid.n[a] > 1).collect();
    let exact = if config.model.kind == ModelKind::Linear {
        Some(exact_moments(
            &*base.model,
            base.initial_mean,
            base.initial_std,
            t_end,
        ))
    } else {
        None
    };
    let mut runs: Vec<(ConvergenceRow, [f64; 4], [[f64; 4]; 4])> = Vec::new();
    for &scheme in schemes {
        for &n in cells {
            for &dt in dts {
                let mut c = config.clone();
                c.grid.n = match base.grid.dofs {
                    Dofs::Two => vec![n; 4],
                    Dofs::One => vec![n; 2],
                };
                c.time.dt = dt;
                c.time.scheme = scheme;
                c.time.save_every = Some(t_end);
                c.output.full_density = false;
                let problem = c.build(base_dir)?;
                on_run(scheme, n, dt);
                let summary = crate::run::solve_in(&problem, pool, &mut |_| Ok(()), &mut |_| {
                    std::ops::ControlFlow::Continue(())
                })?;
                let m = *summary.moments.mean.last().unwrap();
                let s = *summary.moments.cov.last().unwrap();
                runs.push((
                    ConvergenceRow {
                        scheme,
                        splitting: problem.scheme.splitting,
                        cells: n,
                        dt,
                        variance_error: 0.0,
                        mean_error: 0.0,
                        covariance_error: 0.0,
                        wall_s: summary.timing.wall_s,
                        steps: summary.timing.steps,
                        min_density: summary.min_density,
                        max_mass_error: summary.mass.max_abs_error_before_renorm,
                    },
                    m,
                    s,
                ));
            }
        }
    }
    let (reference, (m_ref, s_ref)) = match exact {
        Some(e) => ("exact".to_string(), e),
        None => {
            let last = runs
                .iter()
                .filter(|r| r.0.scheme == *schemes.last().unwrap())
                .max_by(|a, b| {
                    (a.0.cells, -a.0.dt)
                        .partial_cmp(&(b.0.cells, -b.0.dt))
                        .unwrap()
                })
                .unwrap();
            ("finest".to_string(), (last.1, last.2))
        }
    };
    let smax = active.iter().map(|&a| s_ref[a][a]).fold(0.0, f64::max);
    let mut rows = Vec::new();
    for (mut row, m, s) in runs {
        for &a in &active {
            row.variance_error = row
                .variance_error
                .max(((s[a][a] - s_ref[a][a]) / s_ref[a][a]).abs());
            row.mean_error = row.mean_error.max((m[a] - m_ref[a]).abs());
            for &b in &active {
                row.covariance_error = row
                    .covariance_error
                    .max((s[a][b] - s_ref[a][b]).abs() / smax);
            }
        }
        rows.push(row);
    }
    let mut orders = Vec::new();
    for &scheme in schemes {
        let of = |n: usize, dt: f64| {
            rows.iter()
                .find(|r| r.scheme == scheme && r.cells == n && r.dt == dt)
                .map(|r| r.variance_error)
        };
        for &dt in dts {
            for w in cells.windows(2) {
                if let (Some(e1), Some(e2)) = (of(w[0], dt), of(w[1], dt)) {
                    orders.push(ObservedOrder {
                        scheme,
                        kind: "space".into(),
                        from: (w[0], dt),
                        to: (w[1], dt),
                        variance_order: (e1 / e2).ln() / (w[1] as f64 / w[0] as f64).ln(),
                    });
                }
            }
        }
        let nmax = *cells.iter().max().unwrap();
        for w in dts.windows(2) {
            if let (Some(e1), Some(e2)) = (of(nmax, w[0]), of(nmax, w[1])) {
                orders.push(ObservedOrder {
                    scheme,
                    kind: "time".into(),
                    from: (nmax, w[0]),
                    to: (nmax, w[1]),
                    variance_order: (e1 / e2).ln() / (w[0] / w[1]).ln(),
                });
            }
        }
    }
    Ok(ConvergenceReport {
        reference,
        t_end,
        rows,
        orders,
    })
}

/// Exact mean and covariance at `t` of a model with linear drift and constant diffusion,
/// read off the model itself (drift columns from unit probes).
fn exact_moments(
    model: &dyn Model,
    m0: [f64; 4],
    std: [f64; 4],
    t: f64,
) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut a = [[0.0; 4]; 4];
    a[0][2] = 1.0;
    a[1][3] = 1.0;
    let a0 = model.accel([0.0; 4]);
    for j in 0..4 {
        let mut x = [0.0; 4];
        x[j] = 1.0;
        let aj = model.accel(x);
        a[2][j] = aj[0] - a0[0];
        a[3][j] = aj[1] - a0[1];
    }
    let dd = model.diffusion([0.0; 4]);
    let mut d = [[0.0; 4]; 4];
    d[2][2] = dd.d33;
    d[2][3] = dd.d34;
    d[3][2] = dd.d34;
    d[3][3] = dd.d44;
    let mut s0 = [[0.0; 4]; 4];
    for i in 0..4 {
        s0[i][i] = std[i] * std[i];
    }
    linear_moments(a, d, m0, s0, t)
}

/// A Markdown table of the rows (what `fpgait converge` prints).
pub fn markdown_table(r: &ConvergenceReport) -> String {
    let mut s = format!(
        "reference: {} solution at t = {} s\n\n| scheme | splitting | cells/axis | dt (s) | max rel. variance error | max mean error | covariance error | wall (s) |\n|---|---|---|---|---|---|---|---|\n",
        r.reference, r.t_end
    );
    for row in &r.rows {
        s += &format!(
            "| {:?} | {:?} | {} | {} | {:.3} % | {:.2e} | {:.3} % | {:.2} |\n",
            row.scheme,
            row.splitting,
            row.cells,
            row.dt,
            100.0 * row.variance_error,
            row.mean_error,
            100.0 * row.covariance_error,
            row.wall_s
        );
    }
    if !r.orders.is_empty() {
        s += "\n| scheme | refinement | from (cells, dt) | to (cells, dt) | observed order (variance) |\n|---|---|---|---|---|\n";
        for o in &r.orders {
            s += &format!(
                "| {:?} | {} | {:?} | {:?} | {:.2} |\n",
                o.scheme, o.kind, o.from, o.to, o.variance_order
            );
        }
    }
    s
}
