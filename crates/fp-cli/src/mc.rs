//! `fpgait mc CONFIG --paths N --out DIR`: the Euler–Maruyama ensemble of the same SDE
//! ([`fp_core::mc`]); writes `DIR/mc.zarr` and `DIR/summary.json` ([`fp_io::mc`]).

use std::path::Path;

use fp_core::mc::{monte_carlo_closed_loop, monte_carlo_with, summarize, ClosedLoop};
use fp_io::load_config;
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

pub fn run(
    path: &Path,
    out: &Path,
    paths: usize,
    seed: u64,
    substeps: usize,
    policy: Option<&Path>,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    if paths == 0 {
        return Err(miette!("`--paths` = 0: expected at least 1 path"));
    }
    if substeps == 0 {
        return Err(miette!(
            "`--substeps` = 0: expected at least 1 Euler-Maruyama step per solver step"
        ));
    }
    std::fs::create_dir_all(out).into_diagnostic()?;
    if !quiet {
        let noise = match p.telegraph {
            Some((tau, _)) => format!(
                ", coloured noise (Ornstein-Uhlenbeck force, tau_c = {:.4} s)",
                tau
            ),
            None => String::new(),
        };
        eprintln!(
            "monte carlo: {paths} Euler-Maruyama paths x {} steps of dt = {} s on {threads} threads (seed {seed}){noise}",
            p.n_steps * substeps,
            p.dt / substeps as f64
        );
        if let Some((tau, _)) = p.telegraph {
            let h = p.dt / substeps as f64;
            if h > 0.1 * tau {
                eprintln!(
                    "warning: the step {h:.3e} s is more than a tenth of tau_c = {tau:.3e} s: \
                     raise --substeps for an accurate coloured-noise ensemble"
                );
            }
        }
    }
    let loaded = match policy {
        None => None,
        Some(dir) => {
            let lp = fp_io::policy::read_policy(dir).map_err(|e| miette!("`--policy`: {e}"))?;
            let base = path.parent().unwrap_or(Path::new("."));
            let models = fp_core::control::valve_models(p, base, lp.values())
                .map_err(|e| miette!("`--policy`: {e}"))?;
            if !quiet {
                eprintln!(
                    "closed loop: the valve follows the policy in {} ({} settings)",
                    dir.display(),
                    lp.values().len()
                );
            }
            Some((lp, models))
        }
    };
    let r = match &loaded {
        None => monte_carlo_with(p, paths, seed, substeps, None),
        Some((lp, models)) => {
            let closed = ClosedLoop {
                models,
                policy: lp.as_policy(),
            };
            monte_carlo_closed_loop(p, &closed, paths, seed, substeps, None)
        }
    }
    .map_err(|e| miette!("monte carlo failed: {e}"))?;
    let mut summary = summarize(p, &r);
    if let Some(dir) = policy {
        summary.policy = Some(dir.display().to_string());
    }
    let zpath = out.join("mc.zarr");
    fp_io::mc::write_outputs(out, &lc.source, &lc.config, p, &r, &summary).into_diagnostic()?;
    if !quiet {
        eprintln!(
            "simulated {paths} paths in {:.2} s ({:.3e} paths/s, {:.3e} path steps/s)",
            summary.timing.wall_s, summary.timing.paths_per_s, summary.timing.path_steps_per_s
        );
        if let Some(ls) = &summary.limit_state {
            eprintln!(
                "knee histogram at t* = {:.3} s: P(outside {}-{} deg) = {:.4}",
                ls.t_star, ls.band_deg[0], ls.band_deg[1], ls.probability_outside
            );
        }
        if let Some(mk) = &summary.max_knee {
            eprintln!(
                "max knee angle over the swing: median {:.1} deg, 90 % [{:.1}, {:.1}] deg",
                mk.p50_deg, mk.p05_deg, mk.p95_deg
            );
            eprintln!("{}", mk.verdict());
        }
        eprintln!(
            "wrote {} and {}",
            zpath.display(),
            out.join("summary.json").display()
        );
    }
    Ok(())
}
