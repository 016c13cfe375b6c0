//! `fpgait solve CONFIG --out DIR`: run, stream frames to `solution.zarr`, write
//! `summary.json`, print the report.

use std::ops::ControlFlow;
use std::path::Path;

use fp_core::run::{solve, Frame};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use miette::{miette, IntoDiagnostic};
use serde_json::Value;

use crate::output::{store_attrs, write_json_atomic, ZarrWriter};
use crate::{init_threads, load_config};

/// Times of the frames a problem saves (step 0, every `save_every`, and the last step).
pub fn frame_times(n_steps: usize, save_every: usize, dt: f64) -> Vec<f64> {
    let mut t = vec![0.0];
    for k in 1..=n_steps {
        if k % save_every.max(1) == 0 || k == n_steps {
            t.push(k as f64 * dt);
        }
    }
    t
}

pub fn run(path: &Path, out: &Path, threads: Option<usize>, quiet: bool) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    p.check_memory(threads).map_err(|e| miette!("{e}"))?;
    std::fs::create_dir_all(out).into_diagnostic()?;
    let times = frame_times(p.n_steps, p.save_every_steps, p.dt);
    let attrs = store_attrs(&lc.source, &lc.config, p);
    let zpath = out.join("solution.zarr");
    let mut writer =
        ZarrWriter::create(&zpath, &p.grid, &times, p.full_density, attrs).into_diagnostic()?;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::with_draw_target(Some(p.n_steps as u64), ProgressDrawTarget::stderr());
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} {msg} [{bar:30}] {pos}/{len} steps  {elapsed_precise} ETA {eta_precise}",
            )
            .unwrap()
            .progress_chars("=> "),
        );
        b.set_message("solving");
        b
    };
    let mut problem = p.clone();
    problem.full_density = writer.needs_density();
    let mut on_frame = |f: &Frame| -> fp_core::Result<()> {
        writer
            .write_frame(f)
            .map_err(|e| fp_core::FpError::TableFile {
                path: zpath.display().to_string(),
                detail: e.to_string(),
            })
    };
    let mut on_step = |s: &fp_core::solver::StepInfo| {
        bar.set_position(s.step as u64);
        ControlFlow::Continue(())
    };
    let result = solve(&problem, &mut on_frame, &mut on_step);
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            writer.abandon();
            return Err(miette!("solve failed: {e}"));
        }
    };
    if let Some(fr) = &summary.frame {
        write_frame_path(&mut writer, fr, p.grid.dofs).into_diagnostic()?;
    }
    writer.finish().into_diagnostic()?;
    let sj: Value = serde_json::to_value(&summary).into_diagnostic()?;
    write_json_atomic(&out.join("summary.json"), &sj).into_diagnostic()?;
    if !quiet {
        eprintln!(
            "solved {} steps of {} cells in {:.2} s ({:.3e} cell updates/s, {threads} threads)",
            summary.timing.steps,
            summary.timing.cells,
            summary.timing.wall_s,
            summary.timing.cell_updates_per_s
        );
        eprintln!(
            "mass error before renormalization <= {:.2e}; min density {:.3e}",
            summary.mass.max_abs_error_before_renorm, summary.min_density
        );
        for w in &summary.warnings {
            eprintln!("warning: {w}");
        }
        if let Some(q) = summary.quantiles.get("theta_k_deg") {
            let i = q.p50.len() - 1;
            eprintln!(
                "knee at t = {:.3} s: median {:.1} deg, 90 % band [{:.1}, {:.1}] deg",
                summary.times[i], q.p50[i], q.p05[i], q.p95[i]
            );
        }
        if let Some(ls) = &summary.limit_state {
            let verdict = if ls.reached {
                "limit state reached"
            } else {
                "limit state not reached"
            };
            let cmp = if ls.reached { ">" } else { "<=" };
            eprintln!(
                "{verdict}: P(knee outside {}-{} deg at t* = {:.3} s) = {:.3} {cmp} {}",
                ls.band_deg[0], ls.band_deg[1], ls.t_star, ls.probability_outside, ls.threshold
            );
        }
        eprintln!(
            "wrote {} and {}",
            zpath.display(),
            out.join("summary.json").display()
        );
    }
    Ok(())
}

/// The moving frame's path as variables over `time`: each axis's box edges
/// (`frame_lo_<axis>`, `frame_hi_<axis>`) and the knee-velocity shear `frame_kshear`.
pub fn write_frame_path(
    w: &mut ZarrWriter,
    fr: &fp_core::run::FrameReport,
    dofs: fp_core::Dofs,
) -> std::io::Result<()> {
    let axes: &[(usize, &str, &str)] = match dofs {
        fp_core::Dofs::Two => &[
            (0, "theta_h", "rad"),
            (1, "theta_k", "rad"),
            (2, "omega_h", "rad/s"),
            (3, "omega_k", "rad/s"),
        ],
        fp_core::Dofs::One => &[(0, "theta", "rad"), (2, "omega", "rad/s")],
    };
    for &(a, name, unit) in axes {
        let lo: Vec<f64> = fr.lo.iter().map(|b| b[a]).collect();
        let hi: Vec<f64> = fr.hi.iter().map(|b| b[a]).collect();
        let what = if a == 3 {
            "moving frame: lower edge of the sheared knee velocity v = omega_k - kshear omega_h"
        } else {
            "moving frame: lower edge of the box"
        };
        w.add_1d(&format!("frame_lo_{name}"), "time", &lo, unit, what)?;
        w.add_1d(
            &format!("frame_hi_{name}"),
            "time",
            &hi,
            unit,
            &what.replace("lower", "upper"),
        )?;
    }
    if dofs == fp_core::Dofs::Two {
        w.add_1d(
            "frame_kshear",
            "time",
            &fr.kshear,
            "1",
            "moving frame: knee-velocity shear s in omega_k = v + s omega_h",
        )?;
    }
    Ok(())
}
