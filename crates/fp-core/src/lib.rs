//! # fp-core: the fpgait Fokker–Planck solver
//!
//! The swing leg is a two-link pendulum driven by generalized-torque white noise, an Itô
//! SDE in `x = (theta_h, theta_k, omega_h, omega_k)`. Its phase-space density obeys
//!
//! ```text
//! dp/dt = - sum_i d_i (a_i p) + sum_{i,j in velocities} d_i d_j (D_ij p),   D = 1/2 b b^T
//! ```
//!
//! with `a_1 = omega_h`, `a_2 = omega_k`, periodic angles and zero-flux velocity walls.
//! `fp-core` solves it by directional splitting (docs/method.md, "The schemes"; [`scheme`]):
//!
//! | stage | module | equation | stability limit |
//! |---|---|---|---|
//! | 1–2 angles | [`operator::advection`] | `p_t + omega p_theta = 0` | sub-cycled `|c| <= 0.8` |
//! | 3–4 velocities | [`operator::chang_cooper`] | `p_t = -d_w[(a - D_w) p - D p_w]` | none (implicit, positive) |
//! | 5 cross | [`operator::cross_diffusion`] | `p_t = 2 d_wh d_wk (D34 p)` | sub-cycled `2|D34| dt/(dwh dwk) <= 1` |
//! | 6 | [`solver`] | renormalize | — |
//!
//! With `[grid] frame = "moving"` the solver works on a box that follows the density
//! ([`frame`]): the same stages in frame coordinates, the cross term by Selling's lattice
//! stencil ([`operator::lattice_diffusion`]), and a conservative positive remap
//! ([`operator::regrid`]) whenever the box changes.
//!
//! Models (drift and diffusion sources) live in [`model`]; the operators see them only
//! through [`model::Model::fill_velocity_plane`]. Configs are parsed and validated in
//! [`config`]; [`run::solve`] is the driver shared by the `fpgait` CLI and the Python
//! package, and [`run::solve_checkpointed`] the same driver with checkpoints a solve can
//! be resumed from (docs/method.md, "Checkpoints").
//!
//! ```no_run
//! use fp_core::config::Config;
//! let cfg = Config::from_toml_str(&std::fs::read_to_string("examples/swing.toml")?)?;
//! let problem = cfg.build(std::path::Path::new("examples"))?;
//! let summary = fp_core::run::solve(&problem, &mut |_frame| Ok(()), &mut |_step| {
//!     std::ops::ControlFlow::Continue(())
//! })?;
//! println!("knee median at the end: {:?}", summary.quantiles["theta_k_deg"].p50.last());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! **Build for x86-64-v3** (AVX2 and FMA; `RUSTFLAGS="-C target-cpu=x86-64-v3"` or a
//! `.cargo/config.toml` in the depending project): the fpgait repository sets it for its
//! own builds, which Cargo does not pass on to dependents. Results are bitwise the same
//! on any baseline; without FMA each `mul_add` becomes a library call and the AVX2 paths
//! scalar loops, several times slower (the README's "Using `fp-core` from Rust").
#![warn(rustdoc::broken_intra_doc_links)]

pub mod config;
pub mod control;
pub mod convergence;
pub mod error;
pub mod exact;
pub mod first_passage;
pub mod frame;
pub mod grid;
pub mod identify;
mod lanes;
pub mod layout;
pub mod mc;
pub mod model;
pub mod noiseless;
pub mod observables;
pub mod operator;
pub mod peclet;
pub mod preflight;
pub mod problem;
pub mod risk;
pub mod run;
pub mod scheme;
pub mod solver;
pub mod special;
pub mod spectral;

pub use error::{FpError, Result};
pub use grid::{Axis, Dofs, Grid};

/// Version of `fp-core`, written into every output.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
