//! Plane-coefficient cache for models that are expensive to evaluate (the trained
//! Neural SDE): the velocity-stage coefficients of every `(theta_h, theta_k)` plane are
//! computed once, in parallel, by the inner model's own
//! [`Model::fill_velocity_plane`], and copied out on every step. The numbers the solver
//! sees are bitwise those of the inner model; pointwise [`Model::accel`] and
//! [`Model::diffusion`] (noiseless trajectory, Monte Carlo) still go to the inner model.
//!
//! Memory: `5 x cells` doubles (the two face-drift, two face-diffusion and one cross
//! field per plane), checked against the machine before allocating.

use std::sync::Arc;

use rayon::prelude::*;

use super::{Model, PlaneCoeffs, VelDiffusion};
use crate::error::{FpError, Result};
use crate::grid::Grid;

/// A model with its plane coefficients tabulated for one grid.
pub struct CachedModel {
    inner: Arc<dyn Model>,
    grid: Grid,
    planes: Vec<PlaneCoeffs>,
}

impl CachedModel {
    /// Bytes the cache needs for `grid`.
    pub fn bytes(grid: &Grid) -> u64 {
        let (nwh, nwk) = (grid.n[2] as u64, grid.n[3] as u64);
        let per_plane = 2 * (nwh + 1) * nwk + 2 * (nwk + 1) * nwh + nwh * nwk;
        8 * per_plane * (grid.n[0] * grid.n[1]) as u64
    }

    /// Tabulate `inner` on `grid`; refuses (before allocating) when the cache would not
    /// fit in the memory available.
    pub fn new(inner: Arc<dyn Model>, grid: &Grid) -> Result<Self> {
        let need = Self::bytes(grid) + grid.memory_bytes(1);
        if let Some(avail) = crate::grid::available_memory_bytes() {
            if need > avail {
                return Err(FpError::GridTooLarge {
                    cells: grid.cells(),
                    bytes: need,
                    available: avail,
                });
            }
        }
        let nk = grid.n[1];
        let planes = (0..grid.n[0] * nk)
            .into_par_iter()
            .map(|ip| {
                let mut c = PlaneCoeffs::new(grid);
                inner.fill_velocity_plane(grid, ip / nk, ip % nk, &mut c);
                c.scratch = Vec::new();
                c
            })
            .collect();
        Ok(CachedModel {
            inner,
            grid: grid.clone(),
            planes,
        })
    }
}

impl Model for CachedModel {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        self.inner.accel(x)
    }

    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
        self.inner.diffusion(x)
    }

    fn accel_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        self.inner.accel_batch(xs, out)
    }

    fn diffusion_batch(&self, xs: &[[f64; 4]], out: &mut [VelDiffusion]) {
        self.inner.diffusion_batch(xs, out)
    }

    fn diffusion_varies_with_velocity(&self) -> bool {
        self.inner.diffusion_varies_with_velocity()
    }

    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        self.inner.constant_diffusion()
    }

    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        if grid.n != self.grid.n || grid.lo != self.grid.lo || grid.d != self.grid.d {
            // A different grid (a convergence study's refinement): evaluate directly.
            return self.inner.fill_velocity_plane(grid, ih, ik, out);
        }
        let c = &self.planes[ih * self.grid.n[1] + ik];
        out.bh.copy_from_slice(&c.bh);
        out.dh.copy_from_slice(&c.dh);
        out.bk.copy_from_slice(&c.bk);
        out.dk.copy_from_slice(&c.dk);
        out.d34.copy_from_slice(&c.d34);
    }

    fn fill_cross_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        if grid.n != self.grid.n || grid.lo != self.grid.lo || grid.d != self.grid.d {
            return self.inner.fill_cross_plane(grid, ih, ik, out);
        }
        out.d34
            .copy_from_slice(&self.planes[ih * self.grid.n[1] + ik].d34);
    }
}
