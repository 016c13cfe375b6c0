//! The discrete Kolmogorov (Fokker–Planck) generator `L` as a sparse matrix,
//! `dp/dt = L p` (docs/method.md, "The schemes", "Kolmogorov operator").
//!
//! **Discretization** (the linear part of the solver's scheme, cell values `p_c`, C-order
//! index of [`crate::grid::Grid::index`]):
//!
//! * angles, `u = omega` at the velocity cell centre, periodic or — on a window — outflow
//!   edges:
//!   - `second_order` ([`GeneratorScheme`]): the upwind-biased `kappa = 1/3` flux
//!     `F_{j+1/2} = u (-p_{j-1} + 5 p_j + 2 p_{j+1}) / 6` for `u > 0` (mirrored for
//!     `u < 0`), whose flux difference is the third-order upwind-biased derivative, with
//!     a fourth-order dissipation that damps the grid-scale modes a central flux would
//!     leave; on a window the inflow edge carries no flux, the outflow edge the upwind
//!     flux `u p`, and ghost cells beyond it hold zero. Linear but not monotone: two
//!     off-diagonal entries per line are negative (`-u/(6 dtheta)` two cells upstream,
//!     `-u/(3 dtheta)` one cell downstream), so the stationary vector can dip below zero
//!     where it is steep on the grid; `spectrum.json` reports that negative mass (on the
//!     1-DOF OU at 64 cells 2e-6; on a two-link leg at 12–20 angle cells 0.26–0.40,
//!     where only `upwind` is usable).
//!   - `upwind` (default): first order, `F = max(u, 0) p_j + min(u, 0) p_{j+1}`, with numerical
//!     diffusion `|u| dtheta / 2` along the angles (on the 1-DOF OU at 64 cells the
//!     stationary variances come out 40 % too large).
//! * velocities, zero flux at the walls, the model's effective drift `b` and diffusion `D`
//!   at the faces, `F = A p_j - B p_{j+1}`:
//!   - `second_order`: central, `A = D/dw + b/2`, `B = D/dw - b/2`, where both are
//!     non-negative (cell Péclet number `|b| dw / D <= 2`), upwind beyond
//!     (`A = max(b, 0)`, `B = max(-b, 0)`): the hybrid scheme of Spalding (1972). Second
//!     order where the density lives, always Metzler. Chang–Cooper's exponential fitting
//!     adds the diffusion `b^2 dw^2 / (12 D)` (from `w / (1 - e^-w) = 1 + w/2 + w^2/12`),
//!     which on the OU at 64 cells is a 1.6 % variance error, against 0.8 % here;
//!   - `upwind`: Chang–Cooper ([`chang_cooper_weights`]), as in the solver.
//! * cross term: `2 d_h d_k (D34 p)` in conservative flux form,
//!   `F_h = -d_k (D34 p)` at `omega_h` faces and `F_k = -d_h (D34 p)` at `omega_k` faces,
//!   both by central differences (average of the two cells beside the face) and zero at
//!   the walls. Away from the walls this is exactly the paper's central mixed difference;
//!   at the walls it carries no flux, so every column sums to zero on a periodic grid
//!   (mass conservation, `1^T L = 0`).
//!
//! **Sign structure**: both velocity fluxes and the upwind angle flux give a Metzler matrix
//! (non-negative off-diagonal, non-positive diagonal); the `kappa = 1/3` angle flux and
//! the central cross term add off-diagonal entries of both signs (the cross term
//! `±D34 / (4 dwh dwk)`, as it does in the solver).
//!
//! **Order**: `second_order` converges at second order in the cell size (stationary
//! moments and eigenvalues; first order only where the cell Péclet number exceeds 2);
//! `upwind` at first order, from the angles.
//!
//! References: J. S. Chang, G. Cooper, J. Comput. Phys. 6 (1970) 1–16; B. van Leer, J.
//! Comput. Phys. 23 (1977) 276–299 (the `kappa` flux family); D. B. Spalding, Int. J.
//! Numer. Meth. Eng. 4 (1972) 551–559 (hybrid differencing);
//! docs/method.md, "The Kolmogorov operator and its spectrum"

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::model::PlaneCoeffs;
use crate::operator::chang_cooper::chang_cooper_weights;
use crate::problem::Problem;

/// Discretization of the assembled generator (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GeneratorScheme {
    /// Second order: the `kappa = 1/3` angle flux and central velocity fluxes where they
    /// are positive (upwind beyond); not monotone along the angles, so it needs a grid
    /// that resolves the density (on a two-link leg at 12–20 angle cells a quarter or more
    /// of the stationary vector's mass is negative).
    SecondOrder,
    /// The linear part of the paper scheme: upwind angles, Chang–Cooper velocities. A
    /// Metzler matrix (non-negative stationary vector), first order along the angles.
    #[default]
    Upwind,
}

impl GeneratorScheme {
    /// Order in the cell size of the stationary measure and eigenvalues.
    pub const fn order(self) -> f64 {
        match self {
            GeneratorScheme::SecondOrder => 2.0,
            GeneratorScheme::Upwind => 1.0,
        }
    }
}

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

/// Assemble `L` for `problem`'s grid and model, `upwind` (see the module docs).
pub fn assemble(problem: &Problem) -> Generator {
    assemble_with(problem, GeneratorScheme::default())
}

/// Assemble `L` with the given discretization.
pub fn assemble_with(problem: &Problem, scheme: GeneratorScheme) -> Generator {
    assemble_parts(problem, Some(scheme))
}

/// The velocity part of `L` alone (Chang–Cooper, as in the solver, and the cross term; no
/// angle advection):
/// the backward risk scheme advances the angles by its own second-order step
/// ([`crate::risk`]).
pub fn assemble_velocity(problem: &Problem) -> Generator {
    assemble_parts(problem, None)
}

fn assemble_parts(problem: &Problem, angles: Option<GeneratorScheme>) -> Generator {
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
        // By column, then row, as one `u64` where both fit in 32 bits: the same order of
        // every pair as the `(c, r)` tuple, so the sort makes the same moves (and sums
        // duplicates in the same order), with one comparison instead of two.
        if n as u64 <= 1 << 32 {
            trip.par_sort_unstable_by_key(|&(r, c, _)| ((c as u64) << 32) | r as u64);
        } else {
            trip.par_sort_unstable_by_key(|&(r, c, _)| (c, r));
        }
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
    angles: Option<GeneratorScheme>,
    t: &mut Vec<(usize, usize, f64)>,
) {
    let [nh, nk, nwh, nwk] = g.n;
    let idx = |a: usize, b: usize, i: usize, j: usize| g.index([a, b, i, j]);
    // Angle transport: the entries of the source cell's column from every face whose
    // flux stencil holds it.
    if let Some(scheme) = angles {
        for (axis, na, dth) in [(0usize, nh, g.d[0]), (1, nk, g.d[1])] {
            if na < 2 {
                continue;
            }
            let here = if axis == 0 { ih } else { ik };
            let cell_at = |a: usize, i: usize, j: usize| {
                if axis == 0 {
                    idx(a, ik, i, j)
                } else {
                    idx(ih, a, i, j)
                }
            };
            // The column depends on the cell only through the sign of its speed.
            let [down, up] = [false, true]
                .map(|positive| angle_column(scheme, here, na, g.periodic[axis], positive));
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
                    let src = idx(ih, ik, i, j);
                    for &(row, w) in if u > 0.0 { &up } else { &down } {
                        t.push((cell_at(row, i, j), src, w * u / dth));
                    }
                }
            }
        }
    }
    // Chang–Cooper along omega_h: face f between cells f-1 and f, lane j.
    let weights = match angles {
        Some(GeneratorScheme::SecondOrder) => hybrid_weights,
        _ => chang_cooper_weights,
    };
    let lam_h = 1.0 / g.d[2];
    for f in 1..nwh {
        for j in 0..nwk {
            let (a, b) = weights(co.bh[f * nwk + j], co.dh[f * nwk + j], g.d[2]);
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
            let (a, b) = weights(co.bk[f * nwh + i], co.dk[f * nwh + i], g.d[3]);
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

/// Flux stencil of angle face `f` (between cells `f - 1` and `f`; `0..=na`, on the circle
/// face `na` is face `0`) in units of `u`: `(cell, weight)` pairs, cells wrapped on the
/// circle, ghost cells of a window dropped (they hold zero).
fn face_stencil(
    flux: GeneratorScheme,
    f: usize,
    na: usize,
    periodic: bool,
    positive: bool,
) -> Vec<(usize, f64)> {
    let fi = f as isize;
    let n = na as isize;
    if !periodic {
        // Window edges: no inflow; the outflow edge is upwind.
        let inflow = (f == 0 && positive) || (f == na && !positive);
        if inflow {
            return Vec::new();
        }
        if f == 0 || f == na {
            return vec![(if f == 0 { 0 } else { na - 1 }, 1.0)];
        }
    }
    // (offset from the face's lower cell f - 1, weight)
    let taps: &[(isize, f64)] = match (flux, positive) {
        (GeneratorScheme::Upwind, true) => &[(0, 1.0)],
        (GeneratorScheme::Upwind, false) => &[(1, 1.0)],
        (GeneratorScheme::SecondOrder, true) => &[(-1, -1.0 / 6.0), (0, 5.0 / 6.0), (1, 2.0 / 6.0)],
        (GeneratorScheme::SecondOrder, false) => &[(0, 2.0 / 6.0), (1, 5.0 / 6.0), (2, -1.0 / 6.0)],
    };
    taps.iter()
        .filter_map(|&(o, w)| {
            let c = fi - 1 + o;
            if periodic {
                Some((c.rem_euclid(n) as usize, w))
            } else {
                (0..n).contains(&c).then_some((c as usize, w))
            }
        })
        .collect()
}

/// The angle-transport entries `(row, weight)` of the column of cell `here` on a line of
/// `na` cells, in units of `u / dtheta`: `dp_r/dt = -(F_{r+1/2} - F_{r-1/2}) / dtheta`
/// summed over the faces whose stencil holds `here`. Rows beyond a window are dropped
/// (that mass leaves). Duplicate rows (short circles) are merged by the assembly.
fn angle_column(
    flux: GeneratorScheme,
    here: usize,
    na: usize,
    periodic: bool,
    positive: bool,
) -> Vec<(usize, f64)> {
    let n = na as isize;
    let h = here as isize;
    // Faces that can hold `here`: its stencils reach at most two cells.
    let mut faces: Vec<usize> = (h - 2..=h + 3)
        .filter_map(|f| {
            if periodic {
                Some(f.rem_euclid(n) as usize)
            } else {
                (0..=n).contains(&f).then_some(f as usize)
            }
        })
        .collect();
    faces.sort_unstable();
    faces.dedup();
    let mut out = Vec::with_capacity(8);
    for f in faces {
        let w: f64 = face_stencil(flux, f, na, periodic, positive)
            .iter()
            .filter(|&&(c, _)| c == here)
            .map(|&(_, w)| w)
            .sum();
        if w == 0.0 {
            continue;
        }
        // Face f lies above cell f - 1 and below cell f (on the circle, face 0 is face na).
        let below = if periodic {
            Some((f + na - 1) % na)
        } else {
            f.checked_sub(1)
        };
        let above = if periodic {
            Some(f % na)
        } else {
            (f < na).then_some(f)
        };
        if let Some(r) = below {
            out.push((r, -w));
        }
        if let Some(r) = above {
            out.push((r, w));
        }
    }
    out
}

/// Hybrid face weights `(A, B)`, `F = A p_j - B p_{j+1}`: central
/// `(D/dw + b/2, D/dw - b/2)` while both are non-negative (`|b| dw / D <= 2`), upwind
/// `(max(b, 0), max(-b, 0))` beyond; `A - B = b` always (consistency), `A, B >= 0`.
#[inline]
fn hybrid_weights(b: f64, d: f64, dw: f64) -> (f64, f64) {
    let c = d / dw;
    (
        (c + 0.5 * b).max(b).max(0.0),
        (c - 0.5 * b).max(-b).max(0.0),
    )
}
