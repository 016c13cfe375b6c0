//! `fpgait solve CONFIG --out DIR`: run, stream frames to `solution.zarr`, write
//! `summary.json`, print the report.

use std::ops::ControlFlow;
use std::path::Path;

use fp_core::run::{solve, Frame};
use fp_io::load_config;
use fp_io::solution::SolutionWriter;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

pub fn run(path: &Path, out: &Path, threads: Option<usize>, quiet: bool) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    p.check_memory(threads).map_err(|e| miette!("{e}"))?;
    let zpath = out.join("solution.zarr");
    let mut writer = SolutionWriter::create(out, &lc.source, p).into_diagnostic()?;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::with_draw_target(
            Some(p.total_steps() as u64),
            ProgressDrawTarget::stderr(),
        );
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
    writer.finish(&summary).into_diagnostic()?;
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
        if let Some((o, ls)) = summary
            .limit_state
            .as_ref()
            .and_then(|ls| ls.over_swing.as_ref().map(|o| (o, ls)))
        {
            eprintln!(
                "knee at t* = {:.3} s: P(outside {}-{} deg) = {:.4} (the at-t* definition)",
                ls.t_star, ls.band_deg[0], ls.band_deg[1], ls.probability_outside
            );
            eprintln!(
                "max knee over the swing: P(above {} deg) = {:.4}, P(never reaches {} deg) = {:.4}",
                o.band_deg[1], o.p_above, o.band_deg[0], o.p_below
            );
        }
        if let Some(fp) = &summary.first_passage {
            let cdf: Vec<String> = fp
                .levels_deg
                .iter()
                .zip(&fp.cdf)
                .map(|(l, c)| format!("{l}: {c:.3}"))
                .collect();
            eprintln!("P(max knee <= L deg): {}", cdf.join(", "));
        }
        if let Some(v) = summary.verdict() {
            eprintln!("{v}");
        }
        eprintln!(
            "wrote {} and {}",
            zpath.display(),
            out.join("summary.json").display()
        );
    }
    Ok(())
}
