//! The risk output directory of `fpgait risk`: `risk.zarr` (the backward Kolmogorov
//! solutions over the grid and the toe-off-plane map) and `risk.json` (the report).

use std::path::Path;

use fp_core::grid::{Axis, Grid};
use fp_core::risk::RiskMap;
use serde_json::json;

use crate::atomic::write_json_atomic;
use crate::zarr::{store_attrs, ZarrWriter};

/// The cells of the hip state `(theta_h, omega_h)` nearest `x` on `g`.
pub fn nearest_hip_cells(g: &Grid, x: [f64; 4]) -> (usize, usize) {
    let near = |ax: Axis, v: f64| -> usize {
        let a = ax as usize;
        (((v - g.lo[a]) / g.d[a]).floor().max(0.0) as usize).min(g.n[a] - 1)
    };
    (near(Axis::ThetaH, x[0]), near(Axis::OmegaH, x[2]))
}

/// The toe-off map `risk(theta_k, omega_k)` at hip cells `(ih, iwh)` (C order).
pub fn toe_off_map(map: &RiskMap, ih: usize, iwh: usize) -> Vec<f64> {
    let g = &map.grid;
    let (nk, nwk) = (g.n[1], g.n[3]);
    let mut out = Vec::with_capacity(nk * nwk);
    for ik in 0..nk {
        for j in 0..nwk {
            out.push(map.risk[g.index([ih, ik, iwh, j])]);
        }
    }
    out
}

/// Write `out/risk.zarr` and `out/risk.json`.
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    map: &RiskMap,
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let g = &map.grid;
    let (ih, iwh) = nearest_hip_cells(g, p.initial_mean);
    let hip = [g.centre(Axis::ThetaH, ih), g.centre(Axis::OmegaH, iwh)];
    let mut attrs = store_attrs(source, config, p);
    let report = serde_json::to_value(&map.report).map_err(std::io::Error::other)?;
    attrs.insert("risk".into(), report.clone());
    attrs.insert("toe_off_hip_state".into(), json!(hip));
    let mut w = ZarrWriter::create_plain(&out.join("risk.zarr"), g, attrs)?;
    let dims4 = ["theta_h", "theta_k", "omega_h", "omega_k"];
    let shape4: Vec<u64> = g.n.iter().map(|&n| n as u64).collect();
    let (lo, hi) = (map.report.band_deg[0], map.report.band_deg[1]);
    w.add_array(
        "risk",
        &dims4,
        shape4.clone(),
        &map.risk,
        "1",
        &format!("P(max knee outside {lo}-{hi} deg over the rest of the swing | state at t = 0)"),
    )?;
    w.add_array(
        "p_above",
        &dims4,
        shape4.clone(),
        &map.u_above,
        "1",
        &format!("P(knee exceeds {hi} deg before t_end | state at t = 0)"),
    )?;
    w.add_array(
        "p_below",
        &dims4,
        shape4,
        &map.u_below,
        "1",
        &format!("P(knee never reaches {lo} deg before t_end | state at t = 0)"),
    )?;
    w.add_array(
        "risk_toe_off",
        &["theta_k", "omega_k"],
        vec![g.n[1] as u64, g.n[3] as u64],
        &toe_off_map(map, ih, iwh),
        "1",
        &format!(
            "risk over the toe-off plane at theta_h = {:.3} rad, omega_h = {:.3} rad/s",
            hip[0], hip[1]
        ),
    )?;
    w.finish()?;
    let mut r = report;
    r["toe_off_hip_state"] = json!(hip);
    r["grid_n"] = json!(g.n);
    write_json_atomic(&out.join("risk.json"), &r)
}
