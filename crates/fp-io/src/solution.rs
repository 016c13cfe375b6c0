//! The output directory of a forward solve: `solution.zarr` (frames streamed as the
//! solver saves them, then the moving frame's path) and `summary.json`. The `fpgait solve`
//! command and the Python `solve(..., out=DIR)` both write through [`SolutionWriter`].

use std::path::{Path, PathBuf};

use fp_core::grid::Dofs;
use fp_core::problem::Problem;
use fp_core::run::{Frame, FrameReport, SolveSummary};
use serde_json::Value;

use crate::atomic::write_json_atomic;
use crate::zarr::{store_attrs, Series, ZarrWriter};

/// Streams one solve into `DIR/solution.zarr` and finishes with `DIR/summary.json`.
pub struct SolutionWriter {
    dir: PathBuf,
    zarr: ZarrWriter,
    dofs: Dofs,
}

impl SolutionWriter {
    /// Create `dir` and the (temporary) store for `problem`'s saved frames; `source` is
    /// the config text recorded in the store's attributes.
    pub fn create(dir: &Path, source: &str, problem: &Problem) -> std::io::Result<Self> {
        Self::create_in(dir, source, problem, None)
    }

    /// As [`create`](Self::create), with the store written inside `dir`'s checkpoint
    /// ([`crate::checkpoint`]) so that a stopped or killed solve can go on filling it.
    /// A checkpoint directory without a state (a run killed before its first
    /// checkpoint) is removed first.
    pub fn create_checkpointed(
        dir: &Path,
        source: &str,
        problem: &Problem,
    ) -> std::io::Result<Self> {
        let work = crate::checkpoint::dir(dir);
        if work.exists() {
            std::fs::remove_dir_all(&work)?;
        }
        std::fs::create_dir_all(&work)?;
        Self::create_in(dir, source, problem, Some(&work.join("solution.zarr")))
    }

    /// The store written at `work` (default: a temporary name beside its destination).
    fn create_in(
        dir: &Path,
        source: &str,
        problem: &Problem,
        work: Option<&Path>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let attrs = store_attrs(source, &problem.config, problem);
        let (dst, times) = (dir.join("solution.zarr"), problem.schedule().times());
        let (g, full) = (&problem.grid, problem.full_density);
        let zarr = match work {
            Some(w) => ZarrWriter::create_at(w, &dst, g, &times, full, attrs)?,
            None => ZarrWriter::create(&dst, g, &times, full, attrs)?,
        };
        Ok(SolutionWriter {
            dir: dir.to_path_buf(),
            zarr,
            dofs: problem.grid.dofs,
        })
    }

    /// The store of a checkpointed solve of `problem` in `dir`, to go on writing frames:
    /// inside the checkpoint, or `dir/solution.zarr` when the solve was stopped cleanly
    /// (then it is moved back into the checkpoint first).
    pub fn resume(dir: &Path, problem: &Problem) -> std::io::Result<Self> {
        let work = crate::checkpoint::dir(dir).join("solution.zarr");
        let dst = dir.join("solution.zarr");
        if !work.exists() {
            if !is_partial(&dst) {
                return Err(std::io::Error::other(format!(
                    "the checkpoint in {} has no solution.zarr, and {} is not the partial store of a                      stopped solve: run without --resume to start again",
                    crate::checkpoint::dir(dir).display(),
                    dst.display()
                )));
            }
            std::fs::rename(&dst, &work)?;
        }
        let zarr = ZarrWriter::reopen(
            &work,
            &dst,
            &problem.grid,
            problem.schedule().times().len(),
            problem.full_density,
        )?;
        Ok(SolutionWriter {
            dir: dir.to_path_buf(),
            zarr,
            dofs: problem.grid.dofs,
        })
    }

    /// After a stop: move the store, frames so far, to `dir/solution.zarr` marked
    /// `partial`, and write `partial` (what was done and how to resume) as
    /// `dir/summary.json`.
    pub fn stop(self, partial: Value) -> std::io::Result<()> {
        self.zarr.finish_partial(partial.clone())?;
        write_json_atomic(&self.dir.join("summary.json"), &partial)
    }

    /// Whether each frame must carry the full density.
    pub fn needs_density(&self) -> bool {
        self.zarr.needs_density()
    }

    /// Store one saved frame.
    pub fn write_frame(&mut self, f: &Frame) -> std::io::Result<()> {
        self.zarr.write_frame(f)
    }

    /// Add the moving frame's path (when there is one), move the store into place and
    /// write `summary.json`; returns the summary as JSON.
    pub fn finish(mut self, summary: &SolveSummary) -> std::io::Result<Value> {
        if let Some(fr) = &summary.frame {
            for series in frame_path_series(fr, self.dofs) {
                self.zarr.add_series(&series)?;
            }
        }
        self.zarr.finish()?;
        let sj = serde_json::to_value(summary).map_err(std::io::Error::other)?;
        write_json_atomic(&self.dir.join("summary.json"), &sj)?;
        Ok(sj)
    }

    /// Remove the temporary store (after an error or an interrupt); nothing in `dir` is
    /// replaced.
    pub fn abandon(self) {
        self.zarr.abandon();
    }
}

/// The moving frame's path as variables over `time`: each axis's box edges
/// (`frame_lo_<axis>`, `frame_hi_<axis>`) and the knee-velocity shear `frame_kshear`.
pub fn frame_path_series(fr: &FrameReport, dofs: Dofs) -> Vec<Series> {
    let axes: &[(usize, &str, &'static str)] = match dofs {
        Dofs::Two => &[
            (0, "theta_h", "rad"),
            (1, "theta_k", "rad"),
            (2, "omega_h", "rad/s"),
            (3, "omega_k", "rad/s"),
        ],
        Dofs::One => &[(0, "theta", "rad"), (2, "omega", "rad/s")],
    };
    let mut out = Vec::new();
    for &(a, name, unit) in axes {
        let lo: Vec<f64> = fr.lo.iter().map(|b| b[a]).collect();
        let hi: Vec<f64> = fr.hi.iter().map(|b| b[a]).collect();
        let what = if a == 3 {
            "moving frame: lower edge of the sheared knee velocity v = omega_k - kshear omega_h"
        } else {
            "moving frame: lower edge of the box"
        };
        out.push(Series::new(
            format!("frame_lo_{name}"),
            "time",
            lo,
            unit,
            what,
        ));
        out.push(Series::new(
            format!("frame_hi_{name}"),
            "time",
            hi,
            unit,
            what.replace("lower", "upper"),
        ));
    }
    if dofs == Dofs::Two {
        out.push(Series::new(
            "frame_kshear",
            "time",
            fr.kshear.clone(),
            "1",
            "moving frame: knee-velocity shear s in omega_k = v + s omega_h",
        ));
    }
    out
}

/// Whether `store` is the partial `solution.zarr` of a stopped solve.
pub fn is_partial(store: &Path) -> bool {
    std::fs::read_to_string(store.join("zarr.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .is_some_and(|v| v["attributes"].get("partial").is_some())
}
