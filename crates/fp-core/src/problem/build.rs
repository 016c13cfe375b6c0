//! Validation of a [`Config`] into a [`Problem`]: the grid (fixed or moving frame, angle
//! windows), the initial condition, the time stepping and the analysis settings; the
//! model comes from [`crate::model::factory`].

use std::path::Path;

use crate::config::check::{fmt_vec, positive};
use crate::config::{Config, FrameKind, GridConfig, ModelKind, NoiseKind};
use crate::error::{FpError, Result};
use crate::grid::{Axis, Dofs, Grid};
use crate::model::factory::{build_model, TableSource};
use crate::operator::limiter::Limiter;
use crate::scheme::{SchemeParams, Splitting};

use super::{LimitDefinition, LimitState, Problem};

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

pub(super) fn build_problem(
    c: &Config,
    base_dir: &Path,
    tables: Option<TableSource>,
) -> Result<Problem> {
    let grid = build_grid(&c.grid)?;
    if tables.is_some() && c.model.kind != ModelKind::Table {
        return Err(FpError::config(
            "model.kind",
            format!("\"{}\"", c.model.kind.name()),
            "\"table\" when table arrays are passed",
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
    let cfl_max = t.cfl.unwrap_or(SchemeParams::default().cfl_max);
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
            let definition =
                match ls.definition.as_deref() {
                    None | Some("at_peak_median") => LimitDefinition::AtPeakMedian,
                    Some("over_swing") => LimitDefinition::OverSwing,
                    Some(o) => return Err(FpError::config(
                        "analysis.limit_state.definition",
                        format!("\"{o}\""),
                        "\"at_peak_median\" (P(knee outside band) at the time of the largest knee \
                         median) or \"over_swing\" (the maximum knee angle over the swing)",
                    )),
                };
            Some(LimitState {
                band_deg: band,
                threshold: thr,
                definition,
            })
        }
    };
    let first_passage_levels_deg = match &c.analysis.first_passage {
        None => Vec::new(),
        Some(fp) => {
            if grid.dofs != Dofs::Two {
                return Err(FpError::config(
                    "analysis.first_passage",
                    "set",
                    "the knee's first passage needs a 2-DOF (4-axis) grid",
                ));
            }
            if fp.levels_deg.is_empty()
                || fp.levels_deg.iter().any(|l| !l.is_finite())
                || fp.levels_deg.windows(2).any(|w| w[0] >= w[1])
            {
                return Err(FpError::config(
                    "analysis.first_passage.levels_deg",
                    fmt_vec(&fp.levels_deg),
                    "one or more finite knee angles in degrees, increasing",
                ));
            }
            fp.levels_deg.clone()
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
        first_passage_levels_deg,
        config: c.clone(),
    })
}
