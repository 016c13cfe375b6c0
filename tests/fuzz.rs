//! Property-based fuzzing (proptest) of everything that reads user files: the TOML
//! config → `Problem` path, the table-model loaders (`.npz`, `.npy`) and the Neural SDE
//! loader (safetensors weights + JSON description). Each input, however mangled, gives
//! `Ok` or an error — never a panic, a hang or an allocation the memory preflight did not
//! allow. `make test` runs a bounded number of cases (`PROPTEST_CASES`, default below);
//! `make fuzz` runs many more.

use std::io::Write;
use std::path::Path;

use fp_core::config::Config;
use fp_core::grid::Grid;
use fp_core::model::mlp::{Description, NeuralSdeModel};
use fp_core::model::table::TableModel;
use fp_core::model::two_link::{Preset, TwoLinkModel};
use proptest::prelude::*;

fn cases(default: u32) -> ProptestConfig {
    let n = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A case's scratch directory, removed when the case ends (kept when it fails).
fn scratch(name: &str) -> crate::common::Scratch {
    crate::common::Scratch::new(&format!("fuzz-{name}"))
}

const BASE: &str = r#"
[grid]
n = [8, 8, 6, 6]
omega_h = [-6.0, 10.0]
omega_k = [-12.0, 12.0]
theta_k = [0.0, 1.6]
frame = "fixed"

[model]
kind = "two_link"
preset = "adult"
knee = { valve = 0.5, flexion_damping = [0.2, 3.0] }

[noise]
kind = "white"
torque_std = [0.5, 0.25]

[initial]
kind = "gaussian"
mean = [-0.17, 0.70, 3.5, 6.0]
std = [0.1, 0.1, 0.5, 0.5]

[time]
t_end = 0.1
dt = 0.01
save_every = 2

[output]
full_density = false
checkpoint_every = 5

[analysis.limit_state]
band_deg = [45.0, 65.0]
threshold = 0.05
definition = "over_swing"

[analysis.first_passage]
levels_deg = [50.0, 60.0]
"#;

/// Values that break assumptions: zero, negatives, huge and tiny numbers, non-finite
/// literals, wrong types.
const NASTY: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "4294967296",
    "18446744073709551615",
    "100000",
    "\"\"",
    "\"x\"",
    "[]",
    "[1]",
    "[0, 0, 0, 0]",
    "[100000, 100000, 100000, 100000]",
    "{}",
    "true",
    "0.5",
    "[nan, 1.0]",
    "[1e9, -1e9]",
];

/// One edit of a config text.
#[derive(Debug, Clone)]
enum Edit {
    /// Replace the value of the `k`-th `key = value` line.
    Value(usize, usize),
    DeleteLine(usize),
    DuplicateLine(usize),
    Truncate(usize),
    InsertBytes(usize, Vec<u8>),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), 0..NASTY.len()).prop_map(|(k, v)| Edit::Value(k, v)),
        1 => any::<usize>().prop_map(Edit::DeleteLine),
        1 => any::<usize>().prop_map(Edit::DuplicateLine),
        1 => any::<usize>().prop_map(Edit::Truncate),
        1 => (any::<usize>(), prop::collection::vec(any::<u8>(), 1..6))
            .prop_map(|(k, b)| Edit::InsertBytes(k, b)),
    ]
}

fn apply(text: &str, e: &Edit) -> String {
    let lines: Vec<&str> = text.lines().collect();
    if lines.is_empty() || !text.contains(" = ") {
        return text.to_string();
    }
    match e {
        Edit::Value(k, v) => {
            let keyed: Vec<usize> = (0..lines.len())
                .filter(|&i| lines[i].contains(" = "))
                .collect();
            let i = keyed[k % keyed.len()];
            let key = lines[i].split(" = ").next().unwrap();
            let mut out: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            out[i] = format!("{key} = {}", NASTY[*v]);
            out.join("\n")
        }
        Edit::DeleteLine(k) => {
            let mut out = lines.clone();
            out.remove(k % lines.len());
            out.join("\n")
        }
        Edit::DuplicateLine(k) => {
            let mut out = lines.clone();
            let i = k % lines.len();
            out.insert(i, lines[i]);
            out.join("\n")
        }
        Edit::Truncate(k) => {
            let mut n = k % text.len();
            while !text.is_char_boundary(n) {
                n -= 1;
            }
            text[..n].to_string()
        }
        Edit::InsertBytes(k, b) => {
            let mut bytes = text.as_bytes().to_vec();
            let i = k % bytes.len();
            bytes.splice(i..i, b.iter().copied());
            String::from_utf8_lossy(&bytes).into_owned()
        }
    }
}

/// The config path of `fpgait check` / `solve` up to the preflight: parse, build, check
/// the memory; a grid the preflight accepts is also solved for one step when small.
fn config_path(text: &str) {
    let Ok(cfg) = Config::from_toml_str(text) else {
        return;
    };
    let Ok(p) = cfg.build(Path::new(".")) else {
        return;
    };
    if p.check_memory(2).is_err() {
        return;
    }
    if p.grid.cells() <= 20_000 && p.total_steps() <= 200 {
        let mut p = p;
        p.n_steps = p.n_steps.min(2);
        let _ = fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
            std::ops::ControlFlow::Continue(())
        });
    }
}

proptest! {
    #![proptest_config(cases(256))]

    /// Mangled configs: no panic from parse, build, preflight or a short solve.
    #[test]
    fn mangled_configs_never_panic(edits in prop::collection::vec(edit(), 1..4)) {
        let mut text = BASE.to_string();
        for e in &edits {
            text = apply(&text, e);
        }
        config_path(&text);
    }

    /// Arbitrary bytes as a config.
    #[test]
    fn random_text_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        config_path(&String::from_utf8_lossy(&bytes));
    }
}

/// A grid that does not fit is refused by the preflight, before anything of its size
/// is allocated (build itself allocates nothing per cell).
#[test]
fn a_grid_beyond_memory_is_refused_before_allocation() {
    let text = BASE.replace("n = [8, 8, 6, 6]", "n = [4096, 4096, 4096, 4096]");
    let p = Config::from_toml_str(&text)
        .unwrap()
        .build(Path::new("."))
        .unwrap();
    let e = p.check_memory(2).unwrap_err().to_string();
    assert!(e.contains("cells"), "{e}");
}

fn grid() -> Grid {
    Config::from_toml_str(BASE)
        .unwrap()
        .build(Path::new("."))
        .unwrap()
        .grid
}

/// A valid `.npz` table for `grid()` (fields `a3, a4, d33, d34, d44`).
fn valid_npz(path: &Path) {
    let g = grid();
    let shape: Vec<usize> = g.n.to_vec();
    let n: usize = shape.iter().product();
    let file = std::fs::File::create(path).unwrap();
    let mut w = ndarray_npy::NpzWriter::new(file);
    for (name, v) in [
        ("a3", 0.1),
        ("a4", -0.2),
        ("d33", 0.3),
        ("d34", 0.01),
        ("d44", 0.2),
    ] {
        let a = ndarray::ArrayD::from_shape_vec(shape.clone(), vec![v; n]).unwrap();
        w.add_array(name, &a).unwrap();
    }
    w.finish().unwrap();
}

/// One byte-level mutation of a file.
fn mutate(bytes: &[u8], at: usize, kind: u8, val: u8) -> Vec<u8> {
    let mut b = bytes.to_vec();
    if b.is_empty() {
        return vec![val];
    }
    let i = at % b.len();
    match kind % 4 {
        0 => b[i] = val,
        1 => b.truncate(i),
        2 => b[i] ^= 1 << (val % 8),
        _ => b
            .splice(i..i, std::iter::repeat_n(val, 1 + (val as usize % 9)))
            .for_each(drop),
    }
    b
}

proptest! {
    #![proptest_config(cases(128))]

    /// Mangled `.npz` tables: the loader returns an error or a valid table.
    #[test]
    fn mangled_npz_tables_never_panic(
        muts in prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..4)
    ) {
        let d = scratch("npz");
        let good = d.join("good.npz");
        valid_npz(&good);
        let mut b = std::fs::read(&good).unwrap();
        for (at, kind, val) in &muts {
            b = mutate(&b, *at, *kind, *val);
        }
        let p = d.join("mangled.npz");
        std::fs::File::create(&p).unwrap().write_all(&b).unwrap();
        let _ = TableModel::from_npz(&grid(), &p);
    }

    /// Mangled `.npy` files, including their header (shape, dtype, order).
    #[test]
    fn mangled_npy_fields_never_panic(
        at in 0usize..128, kind in any::<u8>(), val in any::<u8>()
    ) {
        let d = scratch("npy");
        let g = grid();
        let n: usize = g.n.iter().product();
        let mut files = std::collections::BTreeMap::new();
        for name in ["a3", "a4", "d33", "d34", "d44"] {
            let p = d.join(format!("{name}.npy"));
            let a = ndarray::ArrayD::from_shape_vec(g.n.to_vec(), vec![0.1; n]).unwrap();
            ndarray_npy::write_npy(&p, &a).unwrap();
            files.insert(name.to_string(), p);
        }
        // Mutate within the header (the first 128 bytes) of one field.
        let target = &files["d33"];
        let b = mutate(&std::fs::read(target).unwrap(), at, kind, val);
        std::fs::write(target, b).unwrap();
        let _ = TableModel::from_npy_files(&g, &|name: &str| files.get(name).cloned());
    }
}

/// The weights and description of a small Neural SDE (the layout PyTorch exports).
fn tiny_mlp() -> (Vec<u8>, String) {
    let shapes: &[(&str, Vec<usize>)] = &[
        ("drift.0.weight", vec![4, 5]),
        ("drift.0.bias", vec![4]),
        ("drift.2.weight", vec![2, 4]),
        ("drift.2.bias", vec![2]),
        ("diffusion.0.weight", vec![3, 5]),
        ("diffusion.0.bias", vec![3]),
    ];
    let data: Vec<(String, Vec<usize>, Vec<u8>)> = shapes
        .iter()
        .map(|(k, s)| {
            let n: usize = s.iter().product();
            let bytes = (0..n)
                .flat_map(|i| (0.01 * i as f64).to_le_bytes())
                .collect();
            (k.to_string(), s.clone(), bytes)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = data
        .iter()
        .map(|(k, s, b)| {
            (
                k.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F64, s.clone(), b)
                    .unwrap(),
            )
        })
        .collect();
    let bytes = safetensors::serialize(views, None).unwrap();
    let desc = serde_json::json!({
        "format": "fpgait-neural-sde",
        "version": 1,
        "inputs": ["theta_h", "theta_k", "omega_h", "omega_k", "u"],
        "input_mean": [0.0, 0.5, 0.0, 0.0, 0.5],
        "input_std": [0.2, 0.3, 3.0, 5.0, 0.3],
        "activation": "tanh",
        "drift": {"layers": ["drift.0", "drift.2"]},
        "diffusion": {"layers": ["diffusion.0"]},
        "drift_scale": [10.0, 20.0],
        "diffusion_scale": 1.0,
        "gate_radius": 3.0,
        "valve": 0.5,
        "prior": {}
    });
    (bytes, desc.to_string())
}

fn load_mlp(weights: &[u8], desc: &str) -> Result<NeuralSdeModel, String> {
    let d: Description = serde_json::from_str(desc).map_err(|e| e.to_string())?;
    let prior = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    NeuralSdeModel::from_bytes(weights, "fuzz.safetensors", prior, &d, None)
        .map_err(|e| e.to_string())
}

#[test]
fn the_tiny_network_loads() {
    let (w, d) = tiny_mlp();
    let m = load_mlp(&w, &d).unwrap();
    let a = fp_core::model::Model::accel(&m, [0.0, 0.6, 1.0, 2.0]);
    assert!(a[0].is_finite() && a[1].is_finite());
}

proptest! {
    #![proptest_config(cases(256))]

    /// Mangled weights: the loader returns an error or a working model.
    #[test]
    fn mangled_weights_never_panic(
        muts in prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..4)
    ) {
        let (mut w, d) = tiny_mlp();
        for (at, kind, val) in &muts {
            w = mutate(&w, *at, *kind, *val);
        }
        if let Ok(m) = load_mlp(&w, &d) {
            let _ = fp_core::model::Model::diffusion(&m, [0.0, 0.6, 1.0, 2.0]);
        }
    }

    /// Mangled descriptions (values replaced in the JSON text).
    #[test]
    fn mangled_descriptions_never_panic(at in any::<usize>(), v in 0..NASTY.len()) {
        let (w, d) = tiny_mlp();
        let parts: Vec<&str> = d.split(':').collect();
        let i = 1 + at % (parts.len() - 1);
        let tail = parts[i];
        let cut = tail.find([',', '}']).unwrap_or(tail.len());
        let mut out: Vec<String> = parts.iter().map(|s| s.to_string()).collect();
        out[i] = format!("{}{}", NASTY[v], &tail[cut..]);
        let _ = load_mlp(&w, &out.join(":"));
    }
}
