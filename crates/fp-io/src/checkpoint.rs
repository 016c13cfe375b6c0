//! Checkpoints of `fpgait solve`: `DIR/checkpoint/` holds the solver's state
//! (`state.safetensors`) and the `solution.zarr` the solve is filling, so that
//! `fpgait solve CONFIG --out DIR --resume` goes on from the last checkpoint to bitwise
//! the result of a run that never stopped (docs/outputs.md, "Checkpoints").
//!
//! `state.safetensors` is a plain safetensors file (NumPy and PyTorch read it): the
//! density buffer `p` (the solver's blocked order) and, for coloured noise, the telegraph
//! rate `rate`, both F64; the rest of the state — step, phase, diagnostics, the frame
//! series recorded so far — as the CBOR bytes `progress` (U8), which keep every `f64`
//! bit for bit. Its metadata records the format, the fpgait version and the config (as
//! JSON), against which a resume is checked. The file is written under a temporary name,
//! synced, and renamed over the previous one, so a kill at any moment leaves a complete
//! checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use fp_core::run::{Checkpoint, Progress};
use fp_core::solver::{SolverScalars, SolverState};
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::atomic::{commit, temp_path};

/// The checkpoint directory inside an output directory.
pub fn dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// The state file of the checkpoint of `out`.
pub fn state_path(out: &Path) -> PathBuf {
    dir(out).join("state.safetensors")
}

const FORMAT: &str = "fpgait-solve-checkpoint-1";

#[derive(Serialize, Deserialize)]
struct Envelope {
    scalars: SolverScalars,
    progress: Progress,
}

/// Why a checkpoint cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("no checkpoint in {0}: run without --resume to start the solve")]
    Missing(String),
    #[error(
        "{path} is not a readable fpgait checkpoint ({detail}); remove it and run without --resume"
    )]
    Unreadable { path: String, detail: String },
    #[error(
        "the checkpoint in {path} was written by fpgait {found}; this is fpgait {this}, whose \
         results need not be bitwise the same: run without --resume to start again"
    )]
    Version {
        path: String,
        found: String,
        this: String,
    },
    #[error(
        "the checkpoint in {path} is of another config (`{key}` differs: {found} in the \
         checkpoint, {this} now): resume with the config it was written for, or run without \
         --resume to start again"
    )]
    Config {
        path: String,
        key: String,
        found: String,
        this: String,
    },
    #[error("writing the checkpoint {path}: {detail}")]
    Write { path: String, detail: String },
}

/// The config as the checkpoint records it: everything but `output.checkpoint_every`,
/// which a resume may change.
pub fn config_json(config: &fp_core::config::Config) -> String {
    let mut v = serde_json::to_value(config).unwrap_or(Value::Null);
    if let Some(o) = v.get_mut("output").and_then(Value::as_object_mut) {
        o.remove("checkpoint_every");
    }
    v.to_string()
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    let mut b = Vec::with_capacity(8 * v.len());
    for x in v {
        b.extend_from_slice(&x.to_le_bytes());
    }
    b
}

fn f64_from(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// Write `ckpt` of the solve of `config` to `out`'s checkpoint, atomically.
pub fn write(out: &Path, ckpt: &Checkpoint, config: &str) -> Result<(), CheckpointError> {
    let path = state_path(out);
    let fail = |detail: String| CheckpointError::Write {
        path: path.display().to_string(),
        detail,
    };
    std::fs::create_dir_all(dir(out)).map_err(|e| fail(e.to_string()))?;
    let env = Envelope {
        scalars: ckpt.solver.scalars.clone(),
        progress: ckpt.progress.clone(),
    };
    let mut cbor = Vec::new();
    ciborium::into_writer(&env, &mut cbor).map_err(|e| fail(e.to_string()))?;
    let p = f64_bytes(&ckpt.solver.p);
    let rate = ckpt.solver.rate.as_deref().map(f64_bytes);
    let view = |dtype, n: usize, b| safetensors::tensor::TensorView::new(dtype, vec![n], b);
    let mut tensors = vec![
        ("p", view(Dtype::F64, ckpt.solver.p.len(), &p[..])),
        ("progress", view(Dtype::U8, cbor.len(), &cbor[..])),
    ];
    if let Some(r) = &rate {
        tensors.push(("rate", view(Dtype::F64, r.len() / 8, &r[..])));
    }
    let tensors: Vec<_> = tensors
        .into_iter()
        .map(|(k, v)| v.map(|v| (k, v)))
        .collect::<Result<_, _>>()
        .map_err(|e| fail(e.to_string()))?;
    let pr = &ckpt.progress;
    let meta = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), fp_core::VERSION.to_string()),
        ("config".to_string(), config.to_string()),
        ("step".to_string(), pr.step.to_string()),
        ("total_steps".to_string(), pr.total_steps.to_string()),
        ("phase".to_string(), pr.phase.to_string()),
    ]);
    let tmp = temp_path(&path);
    safetensors::serialize_to_file(tensors, Some(meta), &tmp).map_err(|e| fail(e.to_string()))?;
    let sync = |p: &Path| std::fs::File::open(p).and_then(|f| f.sync_all());
    sync(&tmp).map_err(|e| fail(e.to_string()))?;
    commit(&tmp, &path).map_err(|e| fail(e.to_string()))?;
    // The rename itself is durable once the directory is synced.
    let _ = sync(&dir(out));
    Ok(())
}

/// Read `out`'s checkpoint, refusing one of another format, fpgait version or config.
pub fn read(out: &Path, config: &str) -> Result<Checkpoint, CheckpointError> {
    let path = state_path(out);
    let shown = path.display().to_string();
    if !path.exists() {
        return Err(CheckpointError::Missing(dir(out).display().to_string()));
    }
    let bad = |detail: String| CheckpointError::Unreadable {
        path: shown.clone(),
        detail,
    };
    let bytes = std::fs::read(&path).map_err(|e| bad(e.to_string()))?;
    // One parse of the header: it validates the offsets against the buffer and carries
    // both the string metadata and the tensor table.
    let (n, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let data = &bytes[8 + n..]; // after the 8-byte header length and the header
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |k: &str| meta.get(k).cloned().unwrap_or_default();
    if get("format") != FORMAT {
        return Err(bad(format!("format `{}`", get("format"))));
    }
    if get("version") != fp_core::VERSION {
        return Err(CheckpointError::Version {
            path: shown,
            found: get("version"),
            this: fp_core::VERSION.to_string(),
        });
    }
    if get("config") != config {
        let (key, found, this) = first_difference(&get("config"), config);
        return Err(CheckpointError::Config {
            path: shown,
            key,
            found,
            this,
        });
    }
    let tensor = |name: &str, dtype: Dtype| -> Result<Option<&[u8]>, CheckpointError> {
        match header.info(name) {
            Some(t) if t.dtype == dtype => Ok(Some(&data[t.data_offsets.0..t.data_offsets.1])),
            Some(t) => Err(bad(format!(
                "`{name}` is {:?}, expected {dtype:?}",
                t.dtype
            ))),
            None => Ok(None),
        }
    };
    let p = tensor("p", Dtype::F64)?.ok_or_else(|| bad("no density `p`".into()))?;
    let cbor = tensor("progress", Dtype::U8)?.ok_or_else(|| bad("no `progress`".into()))?;
    let env: Envelope = ciborium::from_reader(cbor).map_err(|e| bad(e.to_string()))?;
    Ok(Checkpoint {
        solver: SolverState {
            p: f64_from(p),
            rate: tensor("rate", Dtype::F64)?.map(f64_from),
            scalars: env.scalars,
        },
        progress: env.progress,
    })
}

/// The first key path where two configs (JSON) differ, with both values.
fn first_difference(a: &str, b: &str) -> (String, String, String) {
    let pa: Value = serde_json::from_str(a).unwrap_or(Value::Null);
    let pb: Value = serde_json::from_str(b).unwrap_or(Value::Null);
    fn walk(a: &Value, b: &Value, at: &str) -> Option<(String, String, String)> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                keys.into_iter().find_map(|k| {
                    let key = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    walk(
                        x.get(k).unwrap_or(&Value::Null),
                        y.get(k).unwrap_or(&Value::Null),
                        &key,
                    )
                })
            }
            _ if a == b => None,
            _ => Some((at.to_string(), a.to_string(), b.to_string())),
        }
    }
    walk(&pa, &pb, "").unwrap_or_else(|| ("(config)".into(), "?".into(), "?".into()))
}

/// Remove `out`'s checkpoint (after the solve finished).
pub fn remove(out: &Path) {
    let _ = std::fs::remove_dir_all(dir(out));
}

#[cfg(test)]
mod tests {
    use super::first_difference;

    #[test]
    fn the_first_difference_names_the_key_path() {
        let (k, a, b) = first_difference(
            r#"{"grid": {"n": [8, 8]}, "dt": 0.01}"#,
            r#"{"grid": {"n": [8, 9]}, "dt": 0.01}"#,
        );
        assert_eq!(
            (k.as_str(), a.as_str(), b.as_str()),
            ("grid.n", "[8,8]", "[8,9]")
        );
    }
}
