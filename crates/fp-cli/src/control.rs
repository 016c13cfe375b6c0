//! `fpgait control CONFIG --out DIR`: the risk-optimal valve of [`fp_core::control`];
//! writes `DIR/policy.zarr` and `DIR/control.json` ([`fp_io::policy`]).

use std::path::Path;

use fp_io::load_config;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

pub fn run(
    path: &Path,
    out: &Path,
    cells: Option<&[usize]>,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    init_threads(threads)?;
    let lc = load_config(path)?;
    let cells = crate::risk::parse_cells(cells)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let bar = progress_bar(quiet);
    let count_only = std::sync::Once::new();
    let on_progress = |p: fp_core::control::ControlProgress| {
        match p.total {
            Some(t) => bar.set_length(t),
            // A schedule: its sweeps end when no phase changes, so no total and no ETA.
            None => count_only.call_once(|| {
                bar.set_style(
                    ProgressStyle::with_template(
                        "{spinner} valve control (schedule sweeps) {pos} steps  {elapsed_precise}",
                    )
                    .unwrap(),
                )
            }),
        }
        bar.set_position(p.done);
    };
    let sol = fp_core::control::solve_with_progress(&lc.problem, base, cells, &on_progress)
        .map_err(|e| miette!("{e}"))?;
    bar.finish_and_clear();
    fp_io::policy::write_outputs(out, &lc.source, &lc.config, &lc.problem, &sol)
        .into_diagnostic()?;
    if !quiet {
        let r = &sol.report;
        let event = match r.definition {
            fp_core::problem::LimitDefinition::OverSwing => format!(
                "max knee outside {}-{} deg over the swing",
                r.band_deg[0], r.band_deg[1]
            ),
            fp_core::problem::LimitDefinition::AtPeakMedian => format!(
                "knee outside {}-{} deg at t* = {:.3} s",
                r.band_deg[0], r.band_deg[1], r.horizon_s
            ),
        };
        let kind = match r.kind {
            fp_core::control::ControlKind::Feedback => "feedback u(t, x)",
            fp_core::control::ControlKind::Schedule => "schedule u(t)",
        };
        eprintln!(
            "valve control ({kind}, {} settings) on {} cells, {} intervals of {} s, in {:.2} s",
            r.values.len(),
            r.cells,
            (r.horizon_s / r.control_interval_s).round(),
            r.control_interval_s,
            r.wall_s
        );
        eprintln!(
            "best constant valve u = {}: P({event}) = {:.4}",
            r.constant.valve, r.constant.probability
        );
        eprintln!(
            "optimal {kind}: P({event}) = {:.4}, {:.4} below the best constant valve (cost {:.4} vs {:.4})",
            r.optimal.probability,
            r.constant.probability - r.optimal.probability,
            r.optimal.cost,
            r.constant.cost
        );
        if let Some(s) = &r.schedule {
            let u: Vec<String> = s
                .index
                .iter()
                .map(|&i| format!("{}", s.values[i]))
                .collect();
            eprintln!("schedule per phase: [{}]", u.join(", "));
        }
        let worst = crate::risk::coarsest(r.cells_per_initial_std);
        if worst < 2.0 {
            eprintln!(
                "warning: {worst:.1} cells per initial standard deviation on the coarsest axis: \
                 the probabilities overstate the risk (the ranking of settings holds); \
                 refine with --cells, and check the policy by simulation"
            );
        }
        eprintln!(
            "check the policy by simulation: fpgait mc {} --policy {} --out DIR",
            path.display(),
            out.display()
        );
        eprintln!(
            "wrote {} and {}",
            out.join("policy.zarr").display(),
            out.join("control.json").display()
        );
    }
    Ok(())
}

/// The control solve's bar on stderr (hidden with `--quiet`, and where stderr is not a
/// terminal): the share of the backward steps done (counted in settings evaluated per
/// cell) with an ETA where their total is known (a feedback valve), a running count
/// otherwise (a schedule).
fn progress_bar(quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    b.set_style(
        ProgressStyle::with_template(
            "{spinner} valve control [{bar:25}] {percent:>3}%  {elapsed_precise} ETA {eta_precise}",
        )
        .unwrap()
        .progress_chars("=> "),
    );
    b
}
