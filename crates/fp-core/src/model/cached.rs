//! Plane-coefficient cache for models that are expensive to evaluate (the trained
//! Neural SDE): the velocity-stage coefficients of each `(theta_h, theta_k)` plane are
//! computed once, by the inner model's own [`Model::fill_velocity_plane`], the first time
//! the plane is asked for (by whichever task of a parallel pass asks), and copied out
//! on every later request. The numbers the solver sees are bitwise those of the inner
//! model; pointwise [`Model::accel`] and [`Model::diffusion`] (noiseless trajectory,
//! Monte Carlo) still go to the inner model, so a run that never fills a plane (the
//! Monte Carlo) never computes the cache.
//!
//! Memory: up to `5 x cells` doubles (the two face-drift, two face-diffusion and one
//! cross field per plane), checked against the machine when the cache is made.

use std::sync::{Arc, OnceLock};

use super::{Model, PlaneCoeffs, VelDiffusion};
use crate::error::{FpError, Result};
use crate::grid::Grid;

/// A model with its plane coefficients tabulated for one grid.
pub struct CachedModel {
    inner: Arc<dyn Model>,
    grid: Grid,
    /// Plane `ih * n_theta_k + ik`, once computed.
    planes: Vec<OnceLock<PlaneCoeffs>>,
}

impl CachedModel {
    /// Bytes the cache needs for `grid`.
    pub fn bytes(grid: &Grid) -> u64 {
        let (nwh, nwk) = (grid.n[2] as u64, grid.n[3] as u64);
        let per_plane = 2 * (nwh + 1) * nwk + 2 * (nwk + 1) * nwh + nwh * nwk;
        8 * per_plane * (grid.n[0] * grid.n[1]) as u64
    }

    /// A cache of `inner` on `grid` (empty: each plane is computed on first use); refuses
    /// when the whole cache would not fit in the memory available.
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
        let planes = (0..grid.n[0] * grid.n[1])
            .map(|_| OnceLock::new())
            .collect();
        Ok(CachedModel {
            inner,
            grid: grid.clone(),
            planes,
        })
    }

    /// The coefficients of plane `(ih, ik)` of `grid`, computed now if they have not
    /// been; `None` on another grid (a convergence study's refinement), which the inner
    /// model then fills directly.
    fn plane(&self, grid: &Grid, ih: usize, ik: usize) -> Option<&PlaneCoeffs> {
        if grid.n != self.grid.n || grid.lo != self.grid.lo || grid.d != self.grid.d {
            return None;
        }
        Some(self.planes[ih * self.grid.n[1] + ik].get_or_init(|| {
            let mut c = PlaneCoeffs::new(&self.grid);
            self.inner.fill_velocity_plane(&self.grid, ih, ik, &mut c);
            c.scratch = Vec::new();
            c
        }))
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

    fn accel_diffusion_batch(&self, xs: &[[f64; 4]], a: &mut [[f64; 2]], d: &mut [VelDiffusion]) {
        self.inner.accel_diffusion_batch(xs, a, d)
    }

    fn diffusion_varies_with_velocity(&self) -> bool {
        self.inner.diffusion_varies_with_velocity()
    }

    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        self.inner.constant_diffusion()
    }

    fn tabulation(&self) -> Option<super::tabulated::TabulationReport> {
        self.inner.tabulation()
    }

    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        let Some(c) = self.plane(grid, ih, ik) else {
            return self.inner.fill_velocity_plane(grid, ih, ik, out);
        };
        out.bh.copy_from_slice(&c.bh);
        out.dh.copy_from_slice(&c.dh);
        out.bk.copy_from_slice(&c.bk);
        out.dk.copy_from_slice(&c.dk);
        out.d34.copy_from_slice(&c.d34);
    }

    fn fill_cross_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        match self.plane(grid, ih, ik) {
            Some(c) => out.d34.copy_from_slice(&c.d34),
            None => self.inner.fill_cross_plane(grid, ih, ik, out),
        }
    }
}
