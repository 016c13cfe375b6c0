//! The discrete Kolmogorov (Fokker–Planck) generator `L` as a sparse matrix,
//! `dp/dt = L p` (docs/method.md, "The schemes", "Kolmogorov operator").
//!
//! **Discretization** (the linear part of the solver's scheme, cell values `p_c`, C-order
//! index of [`crate::grid::Grid::index`]):
//!
//! * angles: first-order upwind fluxes `F = max(u, 0) p_j + min(u, 0) p_{j+1}` with
//!   `u = omega` at the velocity cell centre, periodic or — on a window — outflow edges;
//! * velocities: Chang–Cooper fluxes `F = A p_j - B p_{j+1}` ([`chang_cooper_weights`])
//!   with the model's effective drift and diffusion at the faces, zero flux at the walls;
//! * cross term: `2 d_h d_k (D34 p)` in conservative flux form,
//!   `F_h = -d_k (D34 p)` at `omega_h` faces and `F_k = -d_h (D34 p)` at `omega_k` faces,
//!   both by central differences (average of the two cells beside the face) and zero at
//!   the walls. Away from the walls this is exactly the paper's central mixed difference;
//!   at the walls it carries no flux, so every column sums to zero on a periodic grid
//!   (mass conservation, `1^T L = 0`).
//!
//! **Sign structure**: advection and Chang–Cooper give a Metzler matrix (non-negative
//! off-diagonal, non-positive diagonal); the central cross term adds off-diagonal entries
//! of both signs (`±D34 / (4 dwh dwk)`), as it does in the solver.
//!
//! Reference: J. S. Chang, G. Cooper, J. Comput. Phys. 6 (1970) 1–16; docs/method.md, "The
//! schemes"

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::model::PlaneCoeffs;
use crate::operator::chang_cooper::chang_cooper_weights;
use crate::problem::Problem;

/// A sparse matrix in compressed-column form (sorted rows, no duplicates).
#[derive(Debug, Clone)]
pub struct Generator {
    pub n: usize,
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
    pub val: Vec<f64>,
}

impl Generator {
    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.val.len()
    }

    /// `y = L x`.
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.n {
            let xc = x[c];
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                y[self.row_idx[k]] += self.val[k] * xc;
            }
        }
    }

    /// `sum_r L[r][c]` for every column.
    pub fn column_sums(&self) -> Vec<f64> {
        (0..self.n)
            .map(|c| self.val[self.col_ptr[c]..self.col_ptr[c + 1]].iter().sum())
            .collect()
    }

    /// The faer matrix (for the sparse LU).
    pub fn to_faer(&self, shift: f64) -> faer::sparse::SparseColMat<usize, f64> {
        let mut trip = Vec::with_capacity(self.nnz() + self.n);
        for c in 0..self.n {
            let mut diag = false;
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                let r = self.row_idx[k];
                let v = if r == c {
                    diag = true;
                    self.val[k] - shift
                } else {
                    self.val[k]
                };
                trip.push(faer::sparse::Triplet::new(r, c, v));
            }
            if !diag && shift != 0.0 {
                trip.push(faer::sparse::Triplet::new(c, c, -shift));
            }
        }
        faer::sparse::SparseColMat::try_new_from_triplets(self.n, self.n, &trip)
            .expect("generator triplets are valid and duplicate-free")
    }
}

/// Assemble `L` for `problem`'s grid and model (see the module docs).
pub fn assemble(problem: &Problem) -> Generator {
    assemble_parts(problem, true)
}

/// The velocity part of `L` alone (Chang–Cooper and cross term, no angle advection):
/// the backward risk scheme advances the angles by its own second-order step
/// ([`crate::risk`]).
pub fn assemble_velocity(problem: &Problem) -> Generator {
    assemble_parts(problem, false)
}

fn assemble_parts(problem: &Problem, angles: bool) -> Generator {
    let g = &problem.grid;
    let [nh, nk, nwh, nwk] = g.n;
    let n = g.cells();
    // Each angle plane contributes the velocity-plane entries of its own cells and the
    // angle fluxes leaving its cells; collect per plane (in parallel), then sort once.
    let per_plane: Vec<Vec<(usize, usize, f64)>> = (0..nh * nk)
        .into_par_iter()
        .map_init(
            || PlaneCoeffs::new(g),
            |co, ip| {
                let (ih, ik) = (ip / nk, ip % nk);
                problem.model.fill_velocity_plane(g, ih, ik, co);
                let mut t = Vec::with_capacity(30 * nwh * nwk);
                plane_entries(g, ih, ik, co, angles, &mut t);
                t
            },
        )
        .collect();
    Generator::from_triplets(n, per_plane.into_iter().flatten().collect())
}

impl Generator {
    /// The matrix of `(row, col, value)` entries (duplicates summed).
    pub fn from_triplets(n: usize, mut trip: Vec<(usize, usize, f64)>) -> Generator {
        trip.par_sort_unstable_by_key(|&(r, c, _)| (c, r));
        let mut col_ptr = vec![0usize; n + 1];
        let mut row_idx = Vec::with_capacity(trip.len());
        let mut val = Vec::with_capacity(trip.len());
        let mut last: Option<(usize, usize)> = None;
        for (r, c, v) in trip {
            if last == Some((r, c)) {
                *val.last_mut().unwrap() += v;
            } else {
                row_idx.push(r);
                val.push(v);
                col_ptr[c + 1] += 1;
                last = Some((r, c));
            }
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        Generator {
            n,
            col_ptr,
            row_idx,
            val,
        }
    }

    /// `y = A^T x` (a gather over the columns of `A`, in parallel; fixed order per entry).
    pub fn matvec_transpose(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(c, v)| {
            let mut s = 0.0;
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                s += self.val[k] * x[self.row_idx[k]];
            }
            *v = s;
        });
    }
}

/// Entries `(row, col, value)` whose column (source cell) lies in angle plane `(ih, ik)`.
fn plane_entries(
    g: &Grid,
    ih: usize,
    ik: usize,
    co: &PlaneCoeffs,
    angles: bool,
    t: &mut Vec<(usize, usize, f64)>,
) {
    let [nh, nk, nwh, nwk] = g.n;
    let idx = |a: usize, b: usize, i: usize, j: usize| g.index([a, b, i, j]);
    // Angle advection, upwind: the flux out of the source cell along its velocity.
    for (axis, na, dth) in [(0usize, nh, g.d[0]), (1, nk, g.d[1])] {
        if na < 2 || !angles {
            continue;
        }
        let here = if axis == 0 { ih } else { ik };
        for i in 0..nwh {
            for j in 0..nwk {
                let u = if axis == 0 {
                    g.centre(Axis::OmegaH, i)
                } else {
                    g.centre(Axis::OmegaK, j)
                };
                if u == 0.0 {
                    continue;
                }
                let rate = u.abs() / dth;
                let src = idx(ih, ik, i, j);
                t.push((src, src, -rate));
                // Downstream neighbour (wrapped, or none past a window edge).
                let next = if u > 0.0 {
                    here as isize + 1
                } else {
                    here as isize - 1
                };
                let dst = if (0..na as isize).contains(&next) {
                    Some(next as usize)
                } else if g.periodic[axis] {
                    Some(next.rem_euclid(na as isize) as usize)
                } else {
                    None
                };
                if let Some(d) = dst {
                    let cell = if axis == 0 {
                        idx(d, ik, i, j)
                    } else {
                        idx(ih, d, i, j)
                    };
                    t.push((cell, src, rate));
                }
            }
        }
    }
    // Chang–Cooper along omega_h: face f between cells f-1 and f, lane j.
    let lam_h = 1.0 / g.d[2];
    for f in 1..nwh {
        for j in 0..nwk {
            let (a, b) = chang_cooper_weights(co.bh[f * nwk + j], co.dh[f * nwk + j], g.d[2]);
            let (lo, hi) = (idx(ih, ik, f - 1, j), idx(ih, ik, f, j));
            // F = A p_lo - B p_hi leaves lo, enters hi.
            t.push((lo, lo, -a * lam_h));
            t.push((hi, lo, a * lam_h));
            t.push((hi, hi, -b * lam_h));
            t.push((lo, hi, b * lam_h));
        }
    }
    let lam_k = 1.0 / g.d[3];
    for f in 1..nwk {
        for i in 0..nwh {
            let (a, b) = chang_cooper_weights(co.bk[f * nwh + i], co.dk[f * nwh + i], g.d[3]);
            let (lo, hi) = (idx(ih, ik, i, f - 1), idx(ih, ik, i, f));
            t.push((lo, lo, -a * lam_k));
            t.push((hi, lo, a * lam_k));
            t.push((hi, hi, -b * lam_k));
            t.push((lo, hi, b * lam_k));
        }
    }
    // Cross term, conservative central form. F_h at omega_h face f, lane j:
    // F_h = -(q[f-1][j+1] - q[f-1][j-1] + q[f][j+1] - q[f][j-1]) / (4 dwk), q = D34 p.
    if nwh > 1 && nwk > 1 {
        let (dwh, dwk) = (g.d[2], g.d[3]);
        let d34 = |i: usize, j: usize| co.d34[i * nwk + j];
        for f in 1..nwh {
            for j in 0..nwk {
                let (lo, hi) = (idx(ih, ik, f - 1, j), idx(ih, ik, f, j));
                for (ci, cj, s) in [
                    (f - 1, j as isize + 1, -1.0),
                    (f - 1, j as isize - 1, 1.0),
                    (f, j as isize + 1, -1.0),
                    (f, j as isize - 1, 1.0),
                ] {
                    if cj < 0 || cj >= nwk as isize {
                        continue;
                    }
                    let cj = cj as usize;
                    let w = s * d34(ci, cj) / (4.0 * dwk);
                    let src = idx(ih, ik, ci, cj);
                    // dp_lo -= F / dwh, dp_hi += F / dwh.
                    t.push((lo, src, -w / dwh));
                    t.push((hi, src, w / dwh));
                }
            }
        }
        for f in 1..nwk {
            for i in 0..nwh {
                let (lo, hi) = (idx(ih, ik, i, f - 1), idx(ih, ik, i, f));
                for (ci, cj, s) in [
                    (i as isize + 1, f - 1, -1.0),
                    (i as isize - 1, f - 1, 1.0),
                    (i as isize + 1, f, -1.0),
                    (i as isize - 1, f, 1.0),
                ] {
                    if ci < 0 || ci >= nwh as isize {
                        continue;
                    }
                    let ci = ci as usize;
                    let w = s * d34(ci, cj) / (4.0 * dwh);
                    let src = idx(ih, ik, ci, cj);
                    t.push((lo, src, -w / dwk));
                    t.push((hi, src, w / dwk));
                }
            }
        }
    }
}
