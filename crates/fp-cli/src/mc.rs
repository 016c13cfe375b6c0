//! `fpgait mc CONFIG --paths N --out DIR`: the Monte Carlo of the same SDE
//! ([`fp_core::mc`]: weak2 or Euler–Maruyama, the step fixed by `--substeps` or chosen by
//! the step control); writes `DIR/mc.zarr` and `DIR/summary.json` ([`fp_io::mc`]).

use std::path::{Path, PathBuf};

use fp_core::mc::{ensemble, ClosedLoop, McOptions, McScheme};
use fp_io::load_config;
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

/// The options of `fpgait mc`.
pub struct McArgs {
    pub paths: usize,
    pub seed: u64,
    pub scheme: String,
    /// `None`: automatic step control.
    pub substeps: Option<usize>,
    pub crossing: bool,
    pub policy: Option<PathBuf>,
}

pub fn run(
    path: &Path,
    out: &Path,
    args: &McArgs,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let scheme: McScheme = args
        .scheme
        .parse()
        .map_err(|_| miette!("`--scheme` = {:?}: expected one of em, weak2", args.scheme))?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    let paths = args.paths;
    if paths == 0 {
        return Err(miette!("`--paths` = 0: expected at least 1 path"));
    }
    if args.substeps == Some(0) {
        return Err(miette!(
            "`--substeps` = 0: expected at least 1 Monte Carlo step per solver step"
        ));
    }
    std::fs::create_dir_all(out).into_diagnostic()?;
    let name = match scheme {
        McScheme::EulerMaruyama => "Euler-Maruyama",
        McScheme::Weak2 => "weak order-2 (Platen)",
    };
    if !quiet {
        let noise = match p.telegraph {
            Some((tau, _)) => format!(
                ", coloured noise (Ornstein-Uhlenbeck force, tau_c = {:.4} s)",
                tau
            ),
            None => String::new(),
        };
        let step = match args.substeps {
            Some(k) => format!("{} steps of dt = {} s", p.n_steps * k, p.dt / k as f64),
            None => format!(
                "step chosen from dt = {} s by its bias estimate (at most dt/{})",
                p.dt,
                fp_core::mc::MAX_SUBSTEPS
            ),
        };
        eprintln!(
            "monte carlo: {paths} {name} paths, {step}, on {threads} threads (seed {})\
             {noise}{}",
            args.seed,
            if args.crossing {
                ""
            } else {
                ", no crossing correction"
            }
        );
        if let (Some((tau, _)), Some(k)) = (p.telegraph, args.substeps) {
            let h = p.dt / k as f64;
            if h > 0.1 * tau {
                eprintln!(
                    "warning: the step {h:.3e} s is more than a tenth of tau_c = {tau:.3e} s: \
                     raise --substeps for an accurate coloured-noise ensemble"
                );
            }
        }
    }
    let loaded = match &args.policy {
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
    let closed = loaded.as_ref().map(|(lp, models)| ClosedLoop {
        models,
        policy: lp.as_policy(),
    });
    let opts = McOptions {
        scheme,
        substeps: 1,
        crossing: args.crossing,
    };
    let (r, mut summary, control) = ensemble(
        p,
        closed.as_ref(),
        paths,
        args.seed,
        &opts,
        args.substeps,
        None,
    )
    .map_err(|e| miette!("monte carlo failed: {e}"))?;
    if let Some(dir) = &args.policy {
        summary.policy = Some(dir.display().to_string());
    }
    let zpath = out.join("mc.zarr");
    fp_io::mc::write_outputs(out, &lc.source, &lc.config, p, &r, &summary).into_diagnostic()?;
    if !quiet {
        if let Some(c) = &control {
            for l in &c.levels {
                let worst = l
                    .checks
                    .iter()
                    .map(|(k, v)| {
                        format!(
                            "{k} {:.4} (bias <= {:.4}, se {:.4})",
                            v.fine, v.bias, v.standard_error
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ");
                eprintln!(
                    "step control: dt/{} {}: {worst}",
                    l.substeps,
                    if l.accepted { "accepted" } else { "refine" }
                );
            }
            if !c.converged {
                eprintln!(
                    "warning: the step bias is still above a third of the standard error at \
                     dt/{}; the probabilities carry the bias bounds printed above",
                    c.substeps
                );
            }
        }
        eprintln!(
            "simulated {paths} paths in {:.2} s ({:.3e} paths/s, {:.3e} path steps/s)",
            summary.timing.wall_s, summary.timing.paths_per_s, summary.timing.path_steps_per_s
        );
        if let Some(t) = &summary.model_tabulation {
            eprintln!("{}", t.describe());
        }
        if let Some(ls) = &summary.limit_state {
            let bias = control
                .as_ref()
                .and_then(|c| c.bias.get("limit_state_at_t_star"))
                .map(|b| format!(" (step bias <= {b:.4})"))
                .unwrap_or_default();
            eprintln!(
                "knee histogram at t* = {:.3} s: P(outside {}-{} deg) = {:.4}{bias}",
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
