//! `fpgait solve CONFIG --out DIR [--resume]`: run, stream frames to `solution.zarr`,
//! write `summary.json`, print the report. With `output.checkpoint_every` the solve
//! writes checkpoints as it goes; SIGINT or SIGTERM stops it at the next step boundary
//! with a checkpoint, a partial store and summary, and the command that resumes it.

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use fp_core::config::CheckpointEvery;
use fp_core::run::{solve_checkpointed, Checkpoint, Checkpointing, Frame};
use fp_io::checkpoint;
use fp_io::load_config;
use fp_io::solution::SolutionWriter;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

/// A solve stopped by a signal: the exit status is `128 + signal`, as a shell reports it.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
#[error("{message}")]
pub struct Stopped {
    pub signal: i32,
    pub message: String,
}

/// SIGINT and SIGTERM set a flag the step loop reads; a second signal while the first
/// is being handled ends the process at once (status `128 + signal`).
fn stop_flags() -> miette::Result<Arc<AtomicUsize>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let which = Arc::new(AtomicUsize::new(0));
    let seen = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, seen.clone())
            .into_diagnostic()?;
        signal_hook::flag::register(sig, seen.clone()).into_diagnostic()?;
        signal_hook::flag::register_usize(sig, which.clone(), sig as usize).into_diagnostic()?;
    }
    Ok(which)
}

pub fn run(
    path: &Path,
    out: &Path,
    threads: Option<usize>,
    quiet: bool,
    resume: bool,
) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    p.check_memory(threads).map_err(|e| miette!("{e}"))?;
    let config = checkpoint::config_json(&p.config);
    let every = p.config.output.checkpoint_every;
    let from = if resume {
        Some(checkpoint::read(out, &config).map_err(|e| miette!("{e}"))?)
    } else {
        if checkpoint::state_path(out).exists() {
            return Err(miette!(
                "{} holds the checkpoint of an unfinished solve: add --resume to go on from it, or \
                 remove {} to start again",
                out.display(),
                checkpoint::dir(out).display()
            ));
        }
        None
    };
    let zpath = out.join("solution.zarr");
    let mut writer = match &from {
        Some(_) => SolutionWriter::resume(out, p),
        None => SolutionWriter::create_checkpointed(out, &lc.source, p),
    }
    .into_diagnostic()?;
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
        b.set_message(if from.is_some() {
            "resuming"
        } else {
            "solving"
        });
        if let Some(c) = &from {
            b.set_position(c.progress.step as u64);
        }
        b
    };
    let signal = stop_flags()?;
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
        if signal.load(Ordering::Relaxed) != 0 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let mut last_save = Instant::now();
    let mut due = |s: &fp_core::solver::StepInfo| match every {
        Some(CheckpointEvery::Steps(n)) => s.step % n == 0,
        Some(CheckpointEvery::Seconds(t)) => {
            let now = last_save.elapsed().as_secs_f64() >= t;
            if now {
                last_save = Instant::now();
            }
            now
        }
        None => false,
    };
    let mut last: Option<fp_core::run::Progress> = None;
    let mut save = |c: &Checkpoint| -> fp_core::Result<()> {
        last = Some(c.progress.clone());
        checkpoint::write(out, c, &config).map_err(|e| fp_core::FpError::TableFile {
            path: checkpoint::state_path(out).display().to_string(),
            detail: e.to_string(),
        })
    };
    let ckpt = Checkpointing {
        resume: from,
        due: &mut due,
        save: &mut save,
    };
    let result = solve_checkpointed(&problem, None, &mut on_frame, &mut on_step, Some(ckpt));
    bar.finish_and_clear();
    let summary = match result {
        Ok(s) => s,
        Err(fp_core::FpError::Interrupted { .. }) if last.is_some() => {
            let sig = signal.load(Ordering::Relaxed) as i32;
            let pr = last.expect("a checkpoint was written");
            let again = format!(
                "fpgait solve {} --out {} --resume",
                path.display(),
                out.display()
            );
            let partial = serde_json::json!({
                "partial": true,
                "version": fp_core::VERSION,
                "stopped_by": signal_name(sig),
                "step": pr.step,
                "total_steps": pr.total_steps,
                "phase": pr.phase,
                "frames_written": pr.frames,
                "checkpoint": checkpoint::state_path(out).display().to_string(),
                "resume": again,
            });
            writer.stop(partial).into_diagnostic()?;
            return Err(Stopped {
                signal: sig,
                message: format!(
                    "stopped by {} at step {} of {}: wrote the checkpoint {} and the partial {} \
                     ({} frames); resume with: {again}",
                    signal_name(sig),
                    pr.step,
                    pr.total_steps,
                    checkpoint::state_path(out).display(),
                    zpath.display(),
                    pr.frames
                ),
            }
            .into());
        }
        Err(e) => {
            // The checkpoint (if any) and its store stay for --resume; without a
            // checkpoint there is nothing to resume from.
            if last.is_none() && !resume {
                writer.abandon();
                checkpoint::remove(out);
            }
            return Err(miette!("solve failed: {e}"));
        }
    };
    writer.finish(&summary).into_diagnostic()?;
    checkpoint::remove(out);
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
        if let Some(t) = &summary.model_tabulation {
            eprintln!("{}", t.describe());
        }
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

fn signal_name(sig: i32) -> &'static str {
    match sig {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}
