//! `fpgait mc CONFIG --paths N --out DIR`: the Euler–Maruyama ensemble of the same SDE
//! ([`fp_core::mc`]); writes `DIR/mc.zarr` (histograms on the FP grid with the names of
//! `solution.zarr`, plus per-path functionals over a `path` dimension) and
//! `DIR/summary.json`.

use std::path::Path;

use fp_core::mc::{monte_carlo, summarize};
use fp_core::observables::Observables;
use fp_core::run::Frame;
use miette::{miette, IntoDiagnostic};
use serde_json::json;

use crate::output::{store_attrs, write_json_atomic, ZarrWriter};
use crate::{init_threads, load_config};

pub fn run(
    path: &Path,
    out: &Path,
    paths: usize,
    seed: u64,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    if paths == 0 {
        return Err(miette!("`--paths` = 0: expected at least 1 path"));
    }
    std::fs::create_dir_all(out).into_diagnostic()?;
    if !quiet {
        eprintln!(
            "monte carlo: {paths} Euler-Maruyama paths x {} steps of dt = {} s on {threads} threads (seed {seed})",
            p.n_steps, p.dt
        );
    }
    let r = monte_carlo(p, paths, seed, None).map_err(|e| miette!("monte carlo failed: {e}"))?;
    let summary = summarize(p, &r);
    let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
    let mut attrs = store_attrs(&lc.source, &lc.config, p);
    attrs.insert(
        "method".into(),
        json!({"name": "euler_maruyama", "paths": paths, "seed": seed, "dt": p.dt}),
    );
    let zpath = out.join("mc.zarr");
    let one = p.grid.dofs == fp_core::grid::Dofs::One;
    let mut w = ZarrWriter::create(&zpath, &p.grid, &times, false, attrs).into_diagnostic()?;
    for (k, f) in r.frames.iter().enumerate() {
        let [pt, ph, pk, pw] = r.marginals(&p.grid, k);
        let obs = Observables {
            p_theta: pt,
            p_theta_h: ph,
            p_theta_k: pk,
            p_omega: pw,
            mass: f.alive as f64 / paths as f64,
            mean: f.mean,
            cov: f.cov,
        };
        let joint = if one { Some(r.joint(&p.grid, k)) } else { None };
        w.write_frame(&Frame {
            index: k,
            t: f.t,
            obs: &obs,
            density: joint.as_deref(),
        })
        .into_diagnostic()?;
    }
    let idx: Vec<f64> = (0..paths).map(|i| i as f64).collect();
    let fun = &r.functionals;
    let kname = if one { "theta_max" } else { "theta_k_max" };
    w.add_1d("path", "path", &idx, "1", "path index").into_diagnostic()?;
    w.add_1d(kname, "path", &fun.theta_k_max, "rad", "largest angle of the path over the run")
        .into_diagnostic()?;
    let deg: Vec<f64> = fun.theta_k_max.iter().map(|v| v.to_degrees()).collect();
    w.add_1d(&format!("{kname}_deg"), "path", &deg, "deg", "largest angle of the path, degrees")
        .into_diagnostic()?;
    w.add_1d(&format!("t_{kname}"), "path", &fun.t_theta_k_max, "s", "time of the largest angle")
        .into_diagnostic()?;
    if !one {
        w.add_1d("theta_h_max", "path", &fun.theta_h_max, "rad", "largest hip angle of the path")
            .into_diagnostic()?;
        w.add_1d("t_theta_h_max", "path", &fun.t_theta_h_max, "s", "time of the largest hip angle")
            .into_diagnostic()?;
    }
    w.add_1d("exit_time", "path", &fun.exit_time, "s", "time the path left an angle window (NaN: never)")
        .into_diagnostic()?;
    w.finish().into_diagnostic()?;
    let sj = serde_json::to_value(&summary).into_diagnostic()?;
    write_json_atomic(&out.join("summary.json"), &sj).into_diagnostic()?;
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
            let (verdict, cmp) = if mk.reached {
                ("limit state reached", ">")
            } else {
                ("limit state not reached", "<=")
            };
            eprintln!(
                "max knee angle over the swing: median {:.1} deg, 90 % [{:.1}, {:.1}] deg",
                mk.p50_deg, mk.p05_deg, mk.p95_deg
            );
            eprintln!(
                "{verdict}: P(max knee outside {}-{} deg) = {:.4} +- {:.4} {cmp} {}",
                mk.band_deg[0], mk.band_deg[1], mk.probability_outside, mk.standard_error, mk.threshold
            );
        }
        eprintln!("wrote {} and {}", zpath.display(), out.join("summary.json").display());
    }
    Ok(())
}
