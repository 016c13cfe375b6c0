//! `fp-io`: the files fpgait reads and writes, shared by the `fpgait` command and the
//! Python bindings so that both write byte-for-byte the same outputs.
//!
//! - [`load`]: a config file read, parsed and built into a [`fp_core::problem::Problem`],
//!   with errors that point at the offending line ([`diagnostics`]);
//! - [`zarr`]: the Zarr v3 stores (layout in `docs/outputs.md`);
//! - [`solution`]: the `solve` output directory (`solution.zarr` + `summary.json`);
//! - [`mc`], [`spectrum`]: the Monte Carlo and spectral output directories;
//! - [`checkpoint`]: the solver state a stopped solve resumes from;
//! - [`atomic`]: write-then-rename, so an interrupted run never replaces a good output.

pub mod atomic;
pub mod checkpoint;
pub mod diagnostics;
pub mod load;
pub mod mc;
pub mod policy;
pub mod risk;
pub mod solution;
pub mod spectrum;
pub mod zarr;

pub use atomic::write_json_atomic;
pub use load::{load_config, LoadedConfig};
pub use zarr::{dims, store_attrs, Series, ZarrWriter};
