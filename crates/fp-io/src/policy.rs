//! The control output directory of `fpgait control`: `policy.zarr` (the optimal valve
//! over time and state, its value, the toe-off maps) and `control.json` (the report), and
//! the policy read back for `fpgait mc --policy DIR`.

use std::path::Path;
use std::sync::Arc;

use fp_core::control::{ControlSolution, FeedbackPolicy, SchedulePolicy};
use fp_core::grid::{Dofs, Grid};
use fp_core::mc::ValvePolicy;
use serde_json::{json, Value};

use crate::atomic::write_json_atomic;
use crate::risk::{nearest_hip_cells, toe_off};
use crate::zarr::{store_attrs, ZarrWriter};

/// A policy read from a control directory.
pub enum LoadedPolicy {
    Feedback(FeedbackPolicy),
    Schedule(SchedulePolicy),
}

impl LoadedPolicy {
    pub fn values(&self) -> &[f64] {
        match self {
            LoadedPolicy::Feedback(p) => &p.values,
            LoadedPolicy::Schedule(p) => &p.values,
        }
    }
    pub fn as_policy(&self) -> &dyn ValvePolicy {
        match self {
            LoadedPolicy::Feedback(p) => p,
            LoadedPolicy::Schedule(p) => p,
        }
    }
}

/// Write `out/policy.zarr` and `out/control.json`.
pub fn write_outputs(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::problem::Problem,
    sol: &ControlSolution,
) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    let g = &sol.grid;
    let r = &sol.report;
    let report = serde_json::to_value(r).map_err(std::io::Error::other)?;
    let mut attrs = store_attrs(source, config, p);
    attrs.insert("control".into(), report.clone());
    let mut meta = policy_meta(sol);
    meta["modes_meaning"] = if sol.value.len() == 2 {
        json!(["the knee has reached the band's lower edge", "not yet"])
    } else {
        json!(["one mode: the band at t*"])
    };
    attrs.insert("policy".into(), meta.clone());
    let mut w = ZarrWriter::create_plain(&out.join("policy.zarr"), g, attrs)?;
    let dims4 = ["theta_h", "theta_k", "omega_h", "omega_k"];
    let modes = sol.value.len();
    let mut dims5 = vec!["mode"];
    dims5.extend(dims4);
    let shape5: Vec<u64> = std::iter::once(modes as u64)
        .chain(g.n.iter().map(|&n| n as u64))
        .collect();
    let flat = |v: &[Vec<f64>]| -> Vec<f64> { v.iter().flatten().copied().collect() };
    w.add_array(
        "risk_optimal",
        &dims5,
        shape5.clone(),
        &flat(&sol.value),
        "1",
        "least limit-state cost from each state at t = 0, per mode (the dynamic program's value)",
    )?;
    w.add_array(
        "risk_constant",
        &dims5,
        shape5,
        &flat(&sol.constant_value),
        "1",
        &format!(
            "limit-state cost from each state at t = 0 with the best constant valve u = {}",
            r.constant.valve
        ),
    )?;
    w.add_array(
        "valve_values",
        &["setting"],
        vec![r.values.len() as u64],
        &r.values,
        "1",
        "the admissible valve settings (valve_index points here)",
    )?;
    // Toe-off maps at the initial mean's hip cells.
    let (ih, iwh) = nearest_hip_cells(g, p.initial_mean);
    let dims_t = ["mode", "theta_k", "omega_k"];
    let shape_t = vec![modes as u64, g.n[1] as u64, g.n[3] as u64];
    w.add_array(
        "risk_optimal_toe_off",
        &dims_t,
        shape_t.clone(),
        &toe_off(g, &sol.value, ih, iwh),
        "1",
        "optimal cost over the toe-off plane at the initial mean's hip state",
    )?;
    w.add_array(
        "risk_constant_toe_off",
        &dims_t,
        shape_t.clone(),
        &toe_off(g, &sol.constant_value, ih, iwh),
        "1",
        "best constant valve's cost over the toe-off plane at the initial mean's hip state",
    )?;
    if let Some(fb) = &sol.feedback {
        let n = g.cells();
        let t0: Vec<Vec<f64>> = (0..modes)
            .map(|m| {
                fb.index[m * n..(m + 1) * n]
                    .iter()
                    .map(|&i| fb.values[i as usize])
                    .collect()
            })
            .collect();
        w.add_array(
            "valve_toe_off",
            &dims_t,
            shape_t,
            &toe_off(g, &t0, ih, iwh),
            "1",
            "optimal valve setting at t = 0 over the toe-off plane at the initial mean's hip state",
        )?;
        let times: Vec<f64> = (0..fb.slices).map(|s| s as f64 * fb.slice_dt).collect();
        w.add_array(
            "time",
            &["time"],
            vec![fb.slices as u64],
            &times,
            "s",
            "start of each control interval",
        )?;
        let mut dims6 = vec!["time", "mode"];
        dims6.extend(dims4);
        let mut shape6 = vec![fb.slices as u64, modes as u64];
        shape6.extend(g.n.iter().map(|&n| n as u64));
        let mut chunk = vec![1u64, 1];
        chunk.extend(g.n.iter().map(|&n| n as u64));
        w.add_array_u8(
            "valve_index",
            &dims6,
            shape6,
            chunk,
            &fb.index,
            "optimal valve setting per control interval, mode and cell, as an index into valve_values",
        )?;
    }
    if let Some(s) = &r.schedule {
        let u: Vec<f64> = s.index.iter().map(|&i| s.values[i]).collect();
        w.add_array(
            "valve_schedule",
            &["phase"],
            vec![u.len() as u64],
            &u,
            "1",
            "optimal valve setting per phase of the swing",
        )?;
        w.add_array(
            "phase_start",
            &["phase"],
            vec![u.len() as u64],
            &s.edges_s[..u.len()],
            "s",
            "start of each phase",
        )?;
    }
    w.finish()?;
    let mut rep = report;
    rep["policy"] = meta;
    write_json_atomic(&out.join("control.json"), &rep)
}

fn policy_meta(sol: &ControlSolution) -> Value {
    let g = &sol.grid;
    let grid = json!({"n": g.n, "lo": g.lo, "d": g.d, "periodic": g.periodic});
    match (&sol.feedback, &sol.report.schedule) {
        (Some(fb), _) => json!({
            "kind": "feedback", "values": fb.values, "slice_dt": fb.slice_dt,
            "slices": fb.slices, "modes": fb.modes, "band_lo_rad": fb.lo, "grid": grid,
        }),
        (None, Some(s)) => json!({
            "kind": "schedule", "values": s.values, "edges_s": s.edges_s, "index": s.index,
        }),
        (None, None) => Value::Null,
    }
}

/// Read the policy of a control directory (`DIR/policy.zarr`); errors say what is
/// missing in words.
pub fn read_policy(dir: &Path) -> Result<LoadedPolicy, String> {
    let store = dir.join("policy.zarr");
    let meta_path = store.join("zarr.json");
    let text = std::fs::read_to_string(&meta_path).map_err(|_| {
        format!(
            "no policy in `{}`: expected the output directory of `fpgait control` (with policy.zarr)",
            dir.display()
        )
    })?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| format!("`{}` is not valid JSON: {e}", meta_path.display()))?;
    let m = &v["attributes"]["policy"];
    let bad = || format!("`{}` has no readable policy metadata", store.display());
    let values: Vec<f64> = serde_json::from_value(m["values"].clone()).map_err(|_| bad())?;
    match m["kind"].as_str() {
        Some("schedule") => Ok(LoadedPolicy::Schedule(SchedulePolicy {
            values,
            edges_s: serde_json::from_value(m["edges_s"].clone()).map_err(|_| bad())?,
            index: serde_json::from_value(m["index"].clone()).map_err(|_| bad())?,
        })),
        Some("feedback") => {
            let gm = &m["grid"];
            let n: [usize; 4] = serde_json::from_value(gm["n"].clone()).map_err(|_| bad())?;
            let grid = Grid {
                n,
                lo: serde_json::from_value(gm["lo"].clone()).map_err(|_| bad())?,
                d: serde_json::from_value(gm["d"].clone()).map_err(|_| bad())?,
                dofs: Dofs::Two,
                periodic: serde_json::from_value(gm["periodic"].clone()).map_err(|_| bad())?,
                kshear: 0.0,
            };
            let slices = m["slices"].as_u64().ok_or_else(bad)? as usize;
            let modes = m["modes"].as_u64().ok_or_else(bad)? as usize;
            let fs = Arc::new(
                zarrs::filesystem::FilesystemStore::new(&store).map_err(|e| e.to_string())?,
            );
            let a = zarrs::array::Array::open(fs, "/valve_index").map_err(|_| bad())?;
            let cells = grid.cells();
            let mut index = Vec::with_capacity(slices * modes * cells);
            for s in 0..slices as u64 {
                for md in 0..modes as u64 {
                    let c: Vec<u8> = a
                        .retrieve_chunk::<Vec<u8>>(&[s, md, 0, 0, 0, 0])
                        .map_err(|e| format!("cannot read `{}`: {e}", store.display()))?;
                    index.extend(c);
                }
            }
            if index.iter().any(|&i| i as usize >= values.len()) {
                return Err(bad());
            }
            Ok(LoadedPolicy::Feedback(FeedbackPolicy {
                grid,
                values,
                slice_dt: m["slice_dt"].as_f64().ok_or_else(bad)?,
                slices,
                modes,
                lo: m["band_lo_rad"].as_f64().ok_or_else(bad)?,
                index,
            }))
        }
        _ => Err(bad()),
    }
}
