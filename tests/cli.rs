//! The real `fpgait` binary in a temporary directory: good configs produce the docs/outputs.md
//! outputs; bad configs give one message naming key, value, line and what is valid, a
//! non-zero exit, and no output.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fpgait"))
}

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data")
        .join(name)
}

/// A test's scratch directory under the system's temporary directory: removed when the
/// test passes, kept after a failure so that its files can be looked at.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

fn tmpdir(tag: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("fpgait-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

#[test]
fn check_reports_and_succeeds() {
    let out = bin()
        .args(["check"])
        .arg(data("small_swing.toml"))
        .output()
        .unwrap();
    let so = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{so}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for needle in [
        "16 x 16 x 10 x 10 = 25600 cells",
        "memory",
        "Courant",
        "sub-steps",
        "peclet",
        "ok",
    ] {
        assert!(so.contains(needle), "missing `{needle}` in:\n{so}");
    }
}

#[test]
fn solve_writes_zarr_and_summary_with_design_keys() {
    let dir = tmpdir("solve");
    let out = bin()
        .args(["solve"])
        .arg(data("small_swing.toml"))
        .arg("--out")
        .arg(&dir)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for k in [
        "times",
        "moments",
        "quantiles",
        "noiseless",
        "mass",
        "min_density",
        "timing",
        "threads",
        "limit_state",
    ] {
        assert!(s.get(k).is_some(), "summary.json lacks `{k}`");
    }
    let nt = s["times"].as_array().unwrap().len();
    assert_eq!(s["moments"]["mean"].as_array().unwrap().len(), nt);
    assert_eq!(s["moments"]["cov"][0].as_array().unwrap().len(), 4);
    for q in ["p05", "p50", "p95"] {
        assert_eq!(
            s["quantiles"]["theta_k_deg"][q].as_array().unwrap().len(),
            nt
        );
        assert_eq!(
            s["quantiles"]["theta_h_deg"][q].as_array().unwrap().len(),
            nt
        );
    }
    assert_eq!(s["noiseless"]["state"].as_array().unwrap().len(), nt);
    assert!(s["mass"]["max_abs_error_before_renorm"].is_number());
    for k in ["wall_s", "steps", "cells", "cell_updates_per_s"] {
        assert!(s["timing"][k].is_number(), "timing.{k}");
    }
    for k in [
        "t_star",
        "band_deg",
        "probability_outside",
        "max_probability",
        "reached",
    ] {
        assert!(s["limit_state"].get(k).is_some(), "limit_state.{k}");
    }
    let z = dir.join("solution.zarr");
    for v in [
        "p_theta",
        "p_theta_h",
        "p_theta_k",
        "p_omega",
        "time",
        "theta_h",
        "theta_h_deg",
        "omega_k_deg",
    ] {
        assert!(
            z.join(v).join("zarr.json").exists(),
            "solution.zarr/{v} missing"
        );
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(z.join("p_theta/zarr.json")).unwrap())
            .unwrap();
    assert_eq!(meta["zarr_format"], 3);
    assert_eq!(
        meta["dimension_names"],
        serde_json::json!(["time", "theta_h", "theta_k"])
    );
    // No temporary files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

fn files_bytes(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if !p.ends_with("zarr.json") {
                out.push((
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn one_and_two_threads_write_bitwise_identical_chunks() {
    let a = tmpdir("t1");
    let b = tmpdir("t2");
    for (d, n) in [(&a, "1"), (&b, "2")] {
        let out = bin()
            .args(["solve"])
            .arg(data("small_linear.toml"))
            .arg("--out")
            .arg(d)
            .args(["--quiet", "--threads", n])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let fa = files_bytes(&a.join("solution.zarr"));
    let fb = files_bytes(&b.join("solution.zarr"));
    assert!(
        fa.len() > 10 && fa.iter().any(|(n, _)| n.starts_with("p/")),
        "{:?}",
        fa.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    assert_eq!(fa, fb);
}

/// Write `text` as a config, run `fpgait check` and `fpgait solve` on it, and return the
/// check's stderr after asserting both fail and write nothing.
fn bad(tag: &str, text: &str) -> String {
    let dir = tmpdir(tag);
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = bin()
        .arg("check")
        .arg(&cfg)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success(), "{tag}: check accepted a bad config");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let res = dir.join("out");
    let out2 = bin()
        .arg("solve")
        .arg(&cfg)
        .arg("--out")
        .arg(&res)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out2.status.success(), "{tag}: solve accepted a bad config");
    assert!(!res.exists(), "{tag}: solve wrote output for a bad config");
    err
}

fn good() -> String {
    std::fs::read_to_string(data("small_linear.toml")).unwrap()
}

fn assert_has(msg: &str, needles: &[&str]) {
    for n in needles {
        assert!(msg.contains(n), "message lacks `{n}`:\n{msg}");
    }
}

#[test]
fn bad_configs_name_key_value_line_and_what_is_valid() {
    let g = good();
    let m = bad("dt", &g.replace("dt = 0.02", "dt = -0.02"));
    assert_has(&m, &["time.dt", "-0.02", "line 23", "> 0"]);
    let m = bad("unknown", &g.replace("[time]", "[time]\ndtt = 3"));
    assert_has(
        &m,
        &["unknown field `dtt`", "line 22", "expected one of", "`dt`"],
    );
    let m = bad(
        "interval",
        &g.replace("omega_h = [-5.0, 5.0]", "omega_h = [5.0, -5.0]"),
    );
    assert_has(&m, &["grid.omega_h", "[5, -5]", "line 4", "lo < hi"]);
    let m = bad("type", &g.replace("t_end = 0.2", "t_end = \"long\""));
    assert_has(
        &m,
        &["time.t_end", "line 22", "invalid type", "expected a number"],
    );
    let m = bad(
        "psd",
        &g.replace("[[0.4, 0.1], [0.1, 0.3]]", "[[0.4, 0.9], [0.9, 0.3]]"),
    );
    assert_has(
        &m,
        &["noise.diffusion", "line 14", "positive semi-definite"],
    );
    let m = bad(
        "cells",
        &g.replace("n = [12, 12, 10, 10]", "n = [12, 12, 10]"),
    );
    assert_has(&m, &["grid.n", "[12, 12, 10]", "line 3"]);
    let m = bad("syntax", &g.replace("[model]", "[model"));
    assert_has(&m, &["line 7"]);
    let sw = std::fs::read_to_string(data("small_swing.toml")).unwrap();
    let m = bad(
        "mass",
        &sw.replace(
            "knee = { valve = 0.5 }",
            "knee = { valve = 0.5 }\nthigh = { mass = -7.5 }",
        ),
    );
    assert_has(&m, &["model.thigh.mass", "-7.5", "line 11", "> 0 (kg)"]);
    let m = bad("valve", &sw.replace("valve = 0.5", "valve = 1.5"));
    assert_has(&m, &["model.knee.valve", "1.5", "line 10", "[0, 1]"]);
    let m = bad("multiple", &g.replace("t_end = 0.2", "t_end = 0.205"));
    assert_has(&m, &["time.t_end", "0.205", "multiple of `time.dt`"]);
    // `model.tabulate` belongs to `mlp` models and takes whole node counts.
    let m = bad(
        "tabulate",
        &g.replace(
            "damping = [0.8, 0.5]",
            "damping = [0.8, 0.5]\ntabulate = [8, 8, 8, 8]",
        ),
    );
    assert_has(
        &m,
        &["model.tabulate", "line 11", "does not apply", "linear"],
    );
    let m = bad(
        "tabulate_type",
        &g.replace(
            "damping = [0.8, 0.5]",
            "damping = [0.8, 0.5]\ntabulate = [8, -8, 8, 8]",
        ),
    );
    assert_has(&m, &["model.tabulate", "line 11", "whole number"]);
}

#[test]
fn a_grid_too_large_is_refused_before_allocating() {
    let g = good().replace("n = [12, 12, 10, 10]", "n = [400, 400, 400, 400]");
    let dir = tmpdir("huge");
    let cfg = dir.join("huge.toml");
    std::fs::write(&cfg, g).unwrap();
    let out = bin().arg("check").arg(&cfg).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_has(&err, &["25600000000 cells", "available", "fewer cells"]);
}

#[test]
fn colored_noise_solves_the_telegraph_equation_with_the_same_outputs() {
    let g = good().replace(
        "kind = \"white\"",
        "kind = \"colored\"\ntau_c = 0.05\ninitial_rate = \"consistent\"",
    );
    let dir = tmpdir("colored");
    let cfg = dir.join("colored.toml");
    std::fs::write(&cfg, g).unwrap();
    let out = bin()
        .arg("solve")
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("o"))
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("o/summary.json")).unwrap())
            .unwrap();
    let t = &s["telegraph"];
    assert_eq!(t["tau_c"], 0.05);
    assert_eq!(t["initial_rate"], "consistent");
    assert!(t["front_speed_bound"][0].as_f64().unwrap() > 0.0);
    assert!(t["max_negative_mass"].is_number());
    assert!(dir.join("o/solution.zarr/p_theta/zarr.json").exists());
    let m = bad(
        "tau",
        &good().replace("kind = \"white\"", "kind = \"colored\""),
    );
    assert_has(&m, &["noise.tau_c", "missing", "correlation time"]);
    let m = bad(
        "tau2",
        &good().replace("kind = \"white\"", "kind = \"white\"\ntau_c = 0.1"),
    );
    assert_has(&m, &["noise.tau_c", "colored"]);
}

/// `fpgait converge` on the 1-DOF OU config: the table, the JSON report with observed
/// orders, and high_order beating paper at every rung.
#[test]
fn converge_reports_errors_and_orders_for_both_schemes() {
    let dir = tmpdir("converge");
    let json = dir.join("conv.json");
    let out = bin()
        .args(["converge"])
        .arg(data("small_ou_1dof.toml"))
        .args(["--cells", "16,32", "--dt", "0.02", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let so = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{so}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        so.contains("reference: exact solution") && so.contains("| HighOrder | Strang | 32 |"),
        "{so}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    let err = |scheme: &str, n: u64| {
        rows.iter()
            .find(|x| x["scheme"] == scheme && x["cells"] == n)
            .unwrap()["variance_error"]
            .as_f64()
            .unwrap()
    };
    for n in [16, 32] {
        assert!(err("high_order", n) < err("paper", n), "n = {n}");
    }
    assert!(r["orders"]
        .as_array()
        .unwrap()
        .iter()
        .any(|o| o["kind"] == "space"));
    // A bad ladder is refused with the flag named.
    let bad = bin()
        .args(["converge"])
        .arg(data("small_ou_1dof.toml"))
        .args(["--scheme", "fast"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("`--scheme`"));
}

/// `fpgait spectrum` with the LU route on a grid whose factorization cannot fit: refused
/// before factoring, the propagator route suggested, nothing written.
#[test]
fn spectrum_refuses_an_lu_that_cannot_fit() {
    let dir = tmpdir("spectrum-big");
    let out = bin()
        .env("FPGAIT_MEMORY_LIMIT_BYTES", "2000000")
        .args(["spectrum"])
        .arg(data("small_ou_1dof.toml"))
        .args(["--route", "lu", "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let se = String::from_utf8_lossy(&out.stderr);
    assert!(se.contains("--route propagator"), "{se}");
    assert!(!dir.join("o").join("spectrum.json").exists());
}

/// `fpgait spectrum --generator second_order` records the generator and its negative
/// stationary mass; an unknown generator, the second-order one on the propagator route, a
/// propagator step that is not positive or one given with the LU route are refused with
/// the flag named and nothing written.
#[test]
fn spectrum_second_order_generator_and_bad_generators() {
    let dir = tmpdir("spectrum-gen");
    let run = |extra: &[&str], sub: &str| {
        bin()
            .args(["spectrum"])
            .arg(data("small_ou_1dof.toml"))
            .args(["--modes", "8", "--quiet"])
            .args(extra)
            .arg("--out")
            .arg(dir.join(sub))
            .output()
            .unwrap()
    };
    // The slowest oscillatory OU pair, -0.4 +- 1.96i: measured 1.9e-4 off at 48 cells with
    // the second-order generator, 9.0e-3 with upwind; negative mass 5.6e-5 and 0.
    let w = (16.0f64 - 0.64).sqrt() / 2.0;
    for (g, sub, pair_err, neg_max) in [
        ("second_order", "so", 0.0..5e-4, 1e-4),
        ("upwind", "up", 5e-3..2e-2, 1e-12),
    ] {
        let out = run(&["--generator", g], sub);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(sub).join("spectrum.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(r["generator"], g);
        let neg = r["stationary"]["negative_mass"].as_f64().unwrap();
        assert!((0.0..neg_max).contains(&neg), "{g}: negative mass {neg}");
        let err = r["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                let (re, im) = (e[0].as_f64().unwrap(), e[1].as_f64().unwrap());
                (re + 0.4).hypot(im - w)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(pair_err.contains(&err), "{g}: pair off by {err}");
    }
    for (extra, want) in [
        (&["--generator", "fourth"][..], "`--generator` = \"fourth\""),
        (
            &["--generator", "second_order", "--route", "propagator"][..],
            "needs `--route` \"lu\"",
        ),
        (&["--propagator-dt", "0"][..], "`--propagator-dt` = 0"),
        (
            &["--propagator-dt", "0.05", "--route", "lu"][..],
            "`--route` is \"lu\"",
        ),
        (&["--krylov-span", "0"][..], "`--krylov-span` = 0"),
        (
            &["--krylov-span", "0.2", "--route", "lu"][..],
            "`--krylov-span` is the time one Krylov-Schur application",
        ),
    ] {
        let out = run(extra, "bad");
        assert!(!out.status.success());
        let se = String::from_utf8_lossy(&out.stderr);
        assert!(se.contains(want), "{se}");
        assert!(!dir.join("bad").join("spectrum.json").exists());
    }
}

#[test]
fn moving_frame_check_and_bad_frame_keys() {
    let out = bin()
        .arg("check")
        .arg(data("small_swing_moving.toml"))
        .output()
        .unwrap();
    let so = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{so}");
    assert_has(
        &so,
        &[
            "frame    moving (span 5 std",
            "cells per std at t = 0: theta_h",
            "lattice stencil",
        ],
    );
    let fixed = bin()
        .arg("check")
        .arg(data("small_swing.toml"))
        .output()
        .unwrap();
    assert_has(
        &String::from_utf8_lossy(&fixed.stdout),
        &["frame    fixed; cells per std at t = 0: theta_h"],
    );
    let sw = std::fs::read_to_string(data("small_swing_moving.toml")).unwrap();
    let m = bad(
        "frame-fixed",
        &sw.replace(
            "frame = \"moving\"",
            "frame = \"fixed\"\nframe_update_every = 2",
        ),
    );
    assert_has(
        &m,
        &[
            "grid.frame_update_every",
            "only with `grid.frame = \"moving\"`",
        ],
    );
    let m = bad(
        "frame-cells",
        &sw.replace(
            "frame = \"moving\"",
            "frame = \"moving\"\nframe_min_cell = [0.01, 0.01]",
        ),
    );
    assert_has(
        &m,
        &["grid.frame_min_cell", "[0.01, 0.01]", "4 cell widths"],
    );
    let m = bad(
        "frame-kind",
        &sw.replace("frame = \"moving\"", "frame = \"sliding\""),
    );
    assert_has(
        &m,
        &[
            "line 6",
            "unknown variant `sliding`",
            "expected `fixed` or `moving`",
        ],
    );
}
