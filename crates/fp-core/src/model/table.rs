//! Drift and diffusion tabulated at the cell centres of the grid (from kernel
//! regression, a trained network, or any user array).
//!
//! Fields (C order, shape = the grid's): `a3`, `a4` (rad/s²), `d33`, `d34`, `d44`
//! (rad²/s³). For a 1-DOF grid the fields are `a` and `d` of shape `(n_theta, n_omega)`.
//! They are validated on load: right shape, every entry finite, `D33 >= 0`, `D44 >= 0`,
//! `D34^2 <= D33 D44` (positive semi-definite), each failure naming the field and index.
//!
//! On faces the drift and `D` are the averages of the two neighbouring centres and the
//! Itô correction is `-(D_{j+1} - D_j) / d omega`; between nodes (for the noiseless
//! trajectory) fields are interpolated multilinearly, periodic in the angles and clamped
//! at the velocity walls.

use std::path::Path;

use ndarray::{ArrayD, IxDyn};

use super::{Model, PlaneCoeffs, VelDiffusion};
use crate::error::{FpError, Result};
use crate::grid::{Dofs, Grid};

/// Fields on the grid, each a flat C-order buffer of `grid.cells()` values.
#[derive(Debug, Clone)]
pub struct TableModel {
    grid: Grid,
    pub a3: Vec<f64>,
    pub a4: Vec<f64>,
    pub d33: Vec<f64>,
    pub d34: Vec<f64>,
    pub d44: Vec<f64>,
}

/// Names of the fields a table file must hold, per number of DOF.
pub fn field_names(dofs: Dofs) -> &'static [&'static str] {
    match dofs {
        Dofs::Two => &["a3", "a4", "d33", "d34", "d44"],
        Dofs::One => &["a", "d"],
    }
}

impl TableModel {
    /// Build from named arrays (as they come from a file or from NumPy), validating them.
    pub fn from_fields(
        grid: &Grid,
        mut get: impl FnMut(&str) -> Result<ArrayD<f64>>,
    ) -> Result<Self> {
        let cells = grid.cells();
        let want: Vec<usize> = match grid.dofs {
            Dofs::Two => grid.n.to_vec(),
            Dofs::One => vec![grid.n[0], grid.n[2]],
        };
        let mut fields = Vec::new();
        for &name in field_names(grid.dofs) {
            let arr = get(name)?;
            if arr.shape() != want.as_slice() {
                return Err(FpError::TableFile {
                    path: name.to_string(),
                    detail: format!(
                        "field `{name}` has shape {:?}, the grid needs {:?}",
                        arr.shape(),
                        want
                    ),
                });
            }
            let flat: Vec<f64> = arr.iter().copied().collect();
            for (i, v) in flat.iter().enumerate() {
                if !v.is_finite() {
                    return Err(FpError::NonFiniteCoefficient {
                        field: name.to_string(),
                        index: unravel(i, &want),
                        value: *v,
                    });
                }
            }
            fields.push(flat);
        }
        let (a3, a4, d33, d34, d44) = match grid.dofs {
            Dofs::Two => {
                let mut it = fields.into_iter();
                let mut next = || it.next().unwrap();
                (next(), next(), next(), next(), next())
            }
            Dofs::One => {
                let mut it = fields.into_iter();
                let a = it.next().unwrap();
                let d = it.next().unwrap();
                (a, vec![0.0; cells], d, vec![0.0; cells], vec![0.0; cells])
            }
        };
        for i in 0..cells {
            let idx = || unravel(i, &want);
            if d33[i] < 0.0 {
                return Err(FpError::NegativeDiffusion {
                    field: if grid.dofs == Dofs::One { "d" } else { "d33" }.into(),
                    index: idx(),
                    detail: format!("D33 = {} < 0; diffusion must be >= 0", d33[i]),
                });
            }
            if d44[i] < 0.0 {
                return Err(FpError::NegativeDiffusion {
                    field: "d44".into(),
                    index: idx(),
                    detail: format!("D44 = {} < 0; diffusion must be >= 0", d44[i]),
                });
            }
            if d34[i] * d34[i] > d33[i] * d44[i] * (1.0 + 1e-12) {
                return Err(FpError::NegativeDiffusion {
                    field: "d34".into(),
                    index: idx(),
                    detail: format!(
                        "D34^2 = {:e} > D33 D44 = {:e}: the velocity diffusion block must be \
                         positive semi-definite",
                        d34[i] * d34[i],
                        d33[i] * d44[i]
                    ),
                });
            }
        }
        Ok(TableModel {
            grid: grid.clone(),
            a3,
            a4,
            d33,
            d34,
            d44,
        })
    }

    /// Load from one `.npz` holding every field, or from a directory-less `.npy` naming
    /// scheme `{stem}_{field}.npy` is not used: give a `.npz`, or a map of `.npy` files
    /// through [`TableModel::from_npy_files`].
    pub fn from_npz(grid: &Grid, path: &Path) -> Result<Self> {
        let shown = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|e| FpError::TableFile {
            path: shown.clone(),
            detail: e.to_string(),
        })?;
        let mut npz = ndarray_npy::NpzReader::new(file).map_err(|e| FpError::TableFile {
            path: shown.clone(),
            detail: e.to_string(),
        })?;
        let names = npz.names().unwrap_or_default();
        Self::from_fields(grid, |name| {
            npz.by_name::<ndarray::OwnedRepr<f64>, IxDyn>(name)
                .map_err(|e| FpError::TableFile {
                    path: shown.clone(),
                    detail: format!(
                        "cannot read float64 array `{name}` ({e}); the file holds {names:?}, \
                         the grid needs {:?}",
                        field_names(grid.dofs)
                    ),
                })
        })
    }

    /// Load each field from its own `.npy` file.
    pub fn from_npy_files(
        grid: &Grid,
        files: &dyn Fn(&str) -> Option<std::path::PathBuf>,
    ) -> Result<Self> {
        Self::from_fields(grid, |name| {
            let p = files(name).ok_or_else(|| FpError::TableFile {
                path: name.to_string(),
                detail: format!("no file given for field `{name}`"),
            })?;
            ndarray_npy::read_npy::<_, ArrayD<f64>>(&p).map_err(|e| FpError::TableFile {
                path: p.display().to_string(),
                detail: format!("cannot read float64 array for `{name}`: {e}"),
            })
        })
    }

    fn interp(&self, f: &[f64], x: [f64; 4]) -> f64 {
        let g = &self.grid;
        let mut lo = [0usize; 4];
        let mut hi = [0usize; 4];
        let mut w = [0.0f64; 4];
        for a in 0..4 {
            let n = g.n[a];
            if n == 1 {
                continue;
            }
            let s = (x[a] - g.lo[a]) / g.d[a] - 0.5;
            if a < 2 {
                let fl = s.floor();
                let i0 = (fl as i64).rem_euclid(n as i64) as usize;
                lo[a] = i0;
                hi[a] = (i0 + 1) % n;
                w[a] = s - fl;
            } else {
                let s = s.clamp(0.0, (n - 1) as f64);
                let i0 = (s.floor() as usize).min(n - 2);
                lo[a] = i0;
                hi[a] = i0 + 1;
                w[a] = s - i0 as f64;
            }
        }
        let mut acc = 0.0;
        for corner in 0..16u32 {
            let mut idx = [0usize; 4];
            let mut wt = 1.0;
            for a in 0..4 {
                let up = corner >> a & 1 == 1;
                if g.n[a] == 1 {
                    if up {
                        wt = 0.0;
                    }
                    continue;
                }
                idx[a] = if up { hi[a] } else { lo[a] };
                wt *= if up { w[a] } else { 1.0 - w[a] };
            }
            if wt != 0.0 {
                acc += wt * f[g.index(idx)];
            }
        }
        acc
    }
}

fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut out = vec![0; shape.len()];
    for a in (0..shape.len()).rev() {
        out[a] = i % shape[a];
        i /= shape[a];
    }
    out
}

impl Model for TableModel {
    fn name(&self) -> &str {
        "table"
    }
    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        [self.interp(&self.a3, x), self.interp(&self.a4, x)]
    }
    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
        VelDiffusion {
            d33: self.interp(&self.d33, x),
            d34: self.interp(&self.d34, x),
            d44: self.interp(&self.d44, x),
        }
    }
    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let base = grid.index([ih, ik, 0, 0]);
        let at = |f: &[f64], i: usize, j: usize| f[base + i * nwk + j];
        for i in 0..nwh {
            for j in 0..nwk {
                out.d34[i * nwk + j] = at(&self.d34, i, j);
            }
        }
        for f in 1..nwh {
            for l in 0..nwk {
                let (dm, dp) = (at(&self.d33, f - 1, l), at(&self.d33, f, l));
                let a = 0.5 * (at(&self.a3, f - 1, l) + at(&self.a3, f, l));
                out.bh[f * nwk + l] = a - (dp - dm) / grid.d[2];
                out.dh[f * nwk + l] = 0.5 * (dm + dp);
            }
        }
        for f in 1..nwk {
            for l in 0..nwh {
                let (dm, dp) = (at(&self.d44, l, f - 1), at(&self.d44, l, f));
                let a = 0.5 * (at(&self.a4, l, f - 1) + at(&self.a4, l, f));
                out.bk[f * nwh + l] = a - (dp - dm) / grid.d[3];
                out.dk[f * nwh + l] = 0.5 * (dm + dp);
            }
        }
    }
}
