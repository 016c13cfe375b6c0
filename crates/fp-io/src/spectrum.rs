//! The spectral output directory: `spectrum.json` (the report) and `modes.zarr` (the
//! stationary measure and the leading eigenmodes as marginals over a `mode` dimension:
//! mode 0 is the stationary measure, mode k the real part of eigenvector k scaled to
//! max |v| = 1).

use std::path::Path;

use fp_core::layout::Blocking;
use fp_core::observables::Observables;
use fp_core::run::Frame;
use fp_core::spectral::SpectrumResult;
use serde_json::json;

use crate::atomic::write_json_atomic;
use crate::zarr::{store_attrs, ZarrWriter};

/// Write `out/spectrum.json` and `out/modes.zarr`.
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    res: &SpectrumResult,
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    write_modes(out, source, config, p, res)?;
    let report = serde_json::to_value(&res.report).map_err(std::io::Error::other)?;
    write_json_atomic(&out.join("spectrum.json"), &report)
}

/// `modes.zarr`: stationary measure and the real parts of the eigenvectors as marginals.
fn write_modes(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    res: &SpectrumResult,
) -> std::io::Result<()> {
    let g = &p.grid;
    let blk = Blocking::new(g.n);
    let mut fields: Vec<Vec<f64>> = Vec::new();
    if !res.stationary.is_empty() {
        fields.push(res.stationary.clone());
    } else {
        fields.push(vec![f64::NAN; g.cells()]);
    }
    for pair in &res.pairs {
        let m = pair
            .vec_re
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()))
            .max(1e-300);
        fields.push(pair.vec_re.iter().map(|v| v / m).collect());
    }
    let idx: Vec<f64> = (0..fields.len()).map(|i| i as f64).collect();
    let mut attrs = store_attrs(source, config, p);
    attrs.insert("eigenvalues".into(), json!(res.report.eigenvalues));
    attrs.insert(
        "modes".into(),
        json!("mode 0: stationary measure; mode k >= 1: Re(eigenvector k) / max|Re|, eigenvalue eigenvalues[k-1]"),
    );
    let mut w = ZarrWriter::create_with_lead(
        &out.join("modes.zarr"),
        g,
        ("mode", "1", "mode index"),
        &idx,
        false,
        attrs,
    )?;
    let mut tiled = vec![0.0; g.cells()];
    for (k, f) in fields.iter().enumerate() {
        blk.to_blocked(f, &mut tiled);
        let obs = Observables::compute(g, &blk, &tiled, 1.0);
        w.write_frame(&Frame {
            index: k,
            t: k as f64,
            obs: &obs,
            density: if g.dofs == fp_core::Dofs::One {
                Some(f)
            } else {
                None
            },
        })?;
    }
    w.finish()
}
