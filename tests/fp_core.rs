//! fp-core's integration tests, built as one binary: each topic is a module in its own
//! file (one compile and link for all of them). Run one topic with
//! `cargo test --release --test fp_core -- monte_carlo::`.

mod common;

mod checkpoint;
mod control;
mod exact;
mod first_passage;
mod fuzz;
mod high_order;
mod identify;
mod mc_weak2;
mod models;
mod monte_carlo;
mod moving_frame;
mod operators;
mod spectral;
mod telegraph;
