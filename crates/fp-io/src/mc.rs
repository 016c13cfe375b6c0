//! The Monte Carlo output directory: `mc.zarr` (histograms on the FP grid with the names
//! of `solution.zarr`, plus per-path functionals over a `path` dimension) and
//! `summary.json`.

use std::path::Path;

use fp_core::mc::{McResult, McSummary};
use fp_core::observables::Observables;
use fp_core::run::Frame;
use serde_json::json;

use crate::atomic::write_json_atomic;
use crate::zarr::{store_attrs, Series, ZarrWriter};

/// Write `out/mc.zarr` and `out/summary.json` for an ensemble (the CLI and Python share
/// this).
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    r: &McResult,
    summary: &McSummary,
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let paths = r.paths;
    let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
    let mut attrs = store_attrs(source, config, p);
    attrs.insert(
        "method".into(),
        json!({
            "name": r.options.scheme.method(),
            "scheme": r.options.scheme,
            "substeps": r.options.substeps,
            "crossing_correction": r.options.crossing,
            "paths": paths,
            "seed": r.seed,
            "dt": r.dt,
        }),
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
    for series in path_series(r, one) {
        w.add_series(&series)?;
    }
    w.finish()?;
    let sj = serde_json::to_value(summary).map_err(std::io::Error::other)?;
    write_json_atomic(&out.join("summary.json"), &sj)
}

/// The per-path variables of `mc.zarr` (over the `path` dimension; the first is the
/// `path` index itself).
pub fn path_series(r: &McResult, one_dof: bool) -> Vec<Series> {
    let fun = &r.functionals;
    let k = if one_dof { "theta_max" } else { "theta_k_max" };
    let s = |name: String, values: Vec<f64>, units, long: &str| {
        Series::new(name, "path", values, units, long)
    };
    let mut v = vec![
        s(
            "path".into(),
            (0..r.paths).map(|i| i as f64).collect(),
            "1",
            "path index",
        ),
        s(
            k.into(),
            fun.theta_k_max.clone(),
            "rad",
            "largest angle of the path over the run",
        ),
        s(
            format!("{k}_deg"),
            fun.theta_k_max.iter().map(|v| v.to_degrees()).collect(),
            "deg",
            "largest angle of the path over the run, degrees",
        ),
        s(
            format!("t_{k}"),
            fun.t_theta_k_max.clone(),
            "s",
            "time of the largest angle",
        ),
    ];
    if !one_dof {
        v.push(s(
            "theta_h_max".into(),
            fun.theta_h_max.clone(),
            "rad",
            "largest hip angle of the path",
        ));
        v.push(s(
            "t_theta_h_max".into(),
            fun.t_theta_h_max.clone(),
            "s",
            "time of the largest hip angle",
        ));
    }
    v.push(s(
        "exit_time".into(),
        fun.exit_time.clone(),
        "s",
        "time the path left an angle window (NaN: never)",
    ));
    v
}
