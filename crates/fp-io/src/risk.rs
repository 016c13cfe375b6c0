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
    toe_off(&map.grid, std::slice::from_ref(&map.risk), ih, iwh)
}

/// Each of `values` (C order on `g`) at the hip cells `(ih, iwh)`, stacked:
/// `(len(values), theta_k, omega_k)`.
pub fn toe_off(g: &Grid, values: &[Vec<f64>], ih: usize, iwh: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len() * g.n[1] * g.n[3]);
    for v in values {
        for ik in 0..g.n[1] {
            for j in 0..g.n[3] {
                out.push(v[g.index([ih, ik, iwh, j])]);
            }
        }
    }
    out
}

/// Write `out/risk.zarr` and `out/risk.json`; the toe-off maps are taken at the hip
/// cells nearest each of `hips` (`(theta_h, omega_h)`; empty: the initial mean's).
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    map: &RiskMap,
    hips: &[[f64; 2]],
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let g = &map.grid;
    let wanted: Vec<[f64; 2]> = if hips.is_empty() {
        vec![[p.initial_mean[0], p.initial_mean[2]]]
    } else {
        hips.to_vec()
    };
    let cells: Vec<(usize, usize)> = wanted
        .iter()
        .map(|h| nearest_hip_cells(g, [h[0], 0.0, h[1], 0.0]))
        .collect();
    let hip_states: Vec<[f64; 2]> = cells
        .iter()
        .map(|&(ih, iwh)| [g.centre(Axis::ThetaH, ih), g.centre(Axis::OmegaH, iwh)])
        .collect();
    let mut attrs = store_attrs(source, config, p);
    let report = serde_json::to_value(&map.report).map_err(std::io::Error::other)?;
    attrs.insert("risk".into(), report.clone());
    attrs.insert("toe_off_hip_states".into(), json!(hip_states));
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
    let maps: Vec<f64> = cells
        .iter()
        .flat_map(|&(ih, iwh)| toe_off_map(map, ih, iwh))
        .collect();
    w.add_array(
        "risk_toe_off",
        &["hip_state", "theta_k", "omega_k"],
        vec![cells.len() as u64, g.n[1] as u64, g.n[3] as u64],
        &maps,
        "1",
        "risk over the toe-off plane (knee angle, knee rate) at each hip state",
    )?;
    let th: Vec<f64> = hip_states.iter().map(|h| h[0]).collect();
    let wh: Vec<f64> = hip_states.iter().map(|h| h[1]).collect();
    w.add_array(
        "hip_theta_h",
        &["hip_state"],
        vec![th.len() as u64],
        &th,
        "rad",
        "thigh angle of each toe-off map (the nearest cell centre)",
    )?;
    w.add_array(
        "hip_omega_h",
        &["hip_state"],
        vec![wh.len() as u64],
        &wh,
        "rad/s",
        "thigh rate of each toe-off map (the nearest cell centre)",
    )?;
    w.finish()?;
    let mut r = report;
    r["toe_off_hip_states"] = json!(hip_states);
    r["grid_n"] = json!(g.n);
    write_json_atomic(&out.join("risk.json"), &r)
}
