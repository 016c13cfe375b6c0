//! `fpgait mc CONFIG --paths N --out DIR`: the Euler–Maruyama ensemble of the same SDE
//! ([`fp_core::mc`]); writes `DIR/mc.zarr` (histograms on the FP grid with the names of
//! `solution.zarr`, plus per-path functionals over a `path` dimension) and
//! `DIR/summary.json`.

use std::path::Path;

use fp_core::mc::{monte_carlo_with, summarize, McResult, McSummary};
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
    substeps: usize,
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
        eprintln!(
            "monte carlo: {paths} Euler-Maruyama paths x {} steps of dt = {} s on {threads} threads (seed {seed})",
            p.n_steps * substeps,
            p.dt / substeps as f64
        );
    }
    let r = monte_carlo_with(p, paths, seed, substeps, None)
        .map_err(|e| miette!("monte carlo failed: {e}"))?;
    let summary = summarize(p, &r);
    let zpath = out.join("mc.zarr");
    write_outputs(out, &lc.source, &lc.config, p, &r, &summary).into_diagnostic()?;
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
                mk.band_deg[0],
                mk.band_deg[1],
                mk.probability_outside,
                mk.standard_error,
                mk.threshold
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

/// Write `out/mc.zarr` and `out/summary.json` for an ensemble (the CLI and Python share
/// this).
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::config::Problem,
    r: &McResult,
    summary: &McSummary,
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let paths = r.paths;
    let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
    let mut attrs = store_attrs(source, config, p);
    attrs.insert(
        "method".into(),
        json!({"name": "euler_maruyama", "paths": paths, "seed": r.seed, "dt": r.dt}),
    );
    let zpath = out.join("mc.zarr");
    let one = p.grid.dofs == fp_core::grid::Dofs::One;
    let mut w = ZarrWriter::create(&zpath, &p.grid, &times, false, attrs)?;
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
        })?;
    }
    for (name, values, unit, long) in path_arrays(r, one) {
        w.add_1d(&name, "path", &values, unit, long)?;
    }
    w.finish()?;
    let sj = serde_json::to_value(summary).map_err(std::io::Error::other)?;
    write_json_atomic(&out.join("summary.json"), &sj)
}

/// The per-path arrays of `mc.zarr`: `(name, values, units, long name)`.
pub fn path_arrays(
    r: &McResult,
    one_dof: bool,
) -> Vec<(String, Vec<f64>, &'static str, &'static str)> {
    let fun = &r.functionals;
    let k = if one_dof { "theta_max" } else { "theta_k_max" };
    let mut v = vec![
        (
            "path".to_string(),
            (0..r.paths).map(|i| i as f64).collect(),
            "1",
            "path index",
        ),
        (
            k.to_string(),
            fun.theta_k_max.clone(),
            "rad",
            "largest angle of the path over the run",
        ),
        (
            format!("{k}_deg"),
            fun.theta_k_max.iter().map(|v| v.to_degrees()).collect(),
            "deg",
            "largest angle of the path over the run, degrees",
        ),
        (
            format!("t_{k}"),
            fun.t_theta_k_max.clone(),
            "s",
            "time of the largest angle",
        ),
    ];
    if !one_dof {
        v.push((
            "theta_h_max".into(),
            fun.theta_h_max.clone(),
            "rad",
            "largest hip angle of the path",
        ));
        v.push((
            "t_theta_h_max".into(),
            fun.t_theta_h_max.clone(),
            "s",
            "time of the largest hip angle",
        ));
    }
    v.push((
        "exit_time".into(),
        fun.exit_time.clone(),
        "s",
        "time the path left an angle window (NaN: never)",
    ));
    v
}
