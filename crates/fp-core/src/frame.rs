//! The density-following (moving) grid: `[grid] frame = "moving"`.
//!
//! A fixed box must hold the whole swing, while the density at any instant fills a small
//! part of it. The moving frame spends the same `grid.n` cells on a box that follows the
//! density: centred on its current mean, each axis as wide as `span` standard deviations
//! on either side (plus the distance the mean will travel before the next update), and,
//! optionally, with the knee velocity replaced by a sheared coordinate in which the local
//! noise is uncorrelated. The method is written out in `docs/moving-frame.md`.
//!
//! **Frame.** A frame is the affine map from grid coordinates
//! `y = (theta_h, theta_k, omega_h, v)` to the lab state,
//!
//! ```text
//! theta_h = y_1,  theta_k = y_2,  omega_h = y_3,  omega_k = v + s omega_h,
//! ```
//!
//! with the grid a uniform box `[lo_a, hi_a]` in `y` ([`FrameBox`]; `s` is
//! [`Grid::kshear`]). The Jacobian is 1, so the density in `y` *is* the lab density.
//! Between updates the frame is constant in time, so the equation in `y` is the lab
//! Fokker–Planck equation with transformed coefficients, and it is solved by the same
//! split operators: `theta_h` is advected with speed `omega_h`, `theta_k` with speed
//! `v + s omega_h` (both constant along angle lines, so the remap stays exact in time),
//! the velocity drift is `(a_3, a_4 - s a_3)` and the diffusion
//! `D' = T^-1 D T^-T`: `D'_33 = D_33`, `D'_34 = D_34 - s D_33`,
//! `D'_44 = D_44 - 2 s D_34 + s^2 D_33` ([`ShearedModel`]). All of this is exact.
//!
//! **Decorrelation** (optional, off by default: on the example swing it removes most
//! negative values but widens the knee band; `docs/moving-frame.md` has the numbers).
//! With `frame_decorrelate`, `s = D_34 / D_33` at the density's mean,
//! which makes `D'_34 = 0` there; the two-link `D` depends on the knee angle through the
//! mass matrix, so over the box `D'_34` is small but not zero — what is approximated is
//! only how small the cross term is, not the equation. That is what makes the positive
//! cross-diffusion splitting of `high_order` applicable on the swing leg, where no
//! axis-aligned velocity grid does.
//!
//! **Updates.** Every `frame_update_every` steps the mean and covariance of the density
//! are computed; the next box is chosen from them ([`choose_box`]) and the density (and
//! the telegraph rate) is moved onto it by a conservative, positive, third-order remap
//! ([`remap_density`], one axis at a time through [`crate::operator::regrid`]). Mass is
//! conserved to round-off when the new box holds the old support; what falls outside
//! (the frame's leak, exponentially small for `span >= 5`) is reported and restored by the
//! renormalization, like the fixed grid's wall losses. Edges of the box that lie on a
//! window edge of the lab domain (`grid.theta_h` / `grid.theta_k`) are outflow edges with
//! exits counted as on the fixed grid; other box edges are not physical and what crosses
//! them is leak.
//!
//! **Outputs.** Moments, quantiles and the limit state are computed from the frame's own
//! density; the marginals written to `solution.zarr` are remapped conservatively onto the
//! fixed lab axes given by the `[grid]` ranges with `grid.n` cells.

use std::sync::Arc;

use rayon::prelude::*;

use crate::grid::{Axis, Dofs, Grid};
use crate::layout::SyncPtr;
use crate::model::{Model, VelDiffusion};
use crate::observables::Observables;
use crate::operator::regrid::{regrid_lanes, Line, RegridWork};

/// Settings of the moving frame (`[grid]` keys `frame_*`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameParams {
    /// Cells per axis of the moving grid (`grid.n`).
    pub n: [usize; 4],
    /// Half-width of the box in standard deviations.
    pub span: f64,
    /// Steps between frame updates.
    pub update_every: usize,
    /// Use the sheared knee velocity that decorrelates the noise.
    pub decorrelate: bool,
    /// Smallest and largest cell widths per axis (rad, rad/s).
    pub min_cell: [f64; 4],
    pub max_cell: [f64; 4],
}

impl FrameParams {
    /// Defaults for a lab grid: span 5, update every step, no decorrelation,
    /// cells between 1/64 of the lab cells and the lab cells themselves (so the moving
    /// grid is never coarser than the fixed one).
    pub fn defaults(lab: &Grid) -> Self {
        FrameParams {
            n: lab.n,
            span: 5.0,
            update_every: 1,
            decorrelate: false,
            min_cell: lab.d.map(|d| d / 64.0),
            max_cell: lab.d,
        }
    }
}

/// One frame: the box in grid coordinates and the knee-velocity shear.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameBox {
    pub lo: [f64; 4],
    pub hi: [f64; 4],
    /// `s` in `omega_k = v + s omega_h`.
    pub kshear: f64,
}

impl FrameBox {
    /// The grid of this box with `n` cells per axis (the frame's `n`; dummy axes of the
    /// lab grid stay dummy). Angle axes are windows (outflow edges); velocity axes have
    /// zero-flux walls.
    pub fn grid(&self, lab: &Grid, n: [usize; 4]) -> Grid {
        let mut g = lab.clone();
        for a in 0..4 {
            if lab.n[a] > 1 {
                g.n[a] = n[a];
                g.lo[a] = self.lo[a];
                g.d[a] = (self.hi[a] - self.lo[a]) / n[a] as f64;
            }
        }
        for a in 0..2 {
            if lab.n[a] > 1 {
                g.periodic[a] = false;
            }
        }
        g.kshear = self.kshear;
        g
    }

    /// Which box edges (`theta_h` lower, upper, `theta_k` lower, upper) lie on an
    /// outflow edge of the lab domain, so that what crosses them is an exit.
    pub fn exit_edges(&self, lab: &Grid) -> [bool; 4] {
        let mut e = [false; 4];
        for a in 0..2 {
            if lab.n[a] > 1 && !lab.periodic[a] {
                let tol = 1e-12 * lab.d[a];
                e[2 * a] = (self.lo[a] - lab.lo[a]).abs() <= tol;
                e[2 * a + 1] = (self.hi[a] - lab.hi(axis(a))).abs() <= tol;
            }
        }
        e
    }
}

fn axis(a: usize) -> Axis {
    [Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK][a]
}

/// The knee-velocity shear `s = D34 / D33` that makes the noise uncorrelated at `x`
/// (0 when `D33 = 0`).
pub fn decorrelating_shear(model: &dyn Model, x: [f64; 4]) -> f64 {
    let d = model.diffusion(x);
    if d.d33 > 0.0 && d.d34.is_finite() {
        d.d34 / d.d33
    } else {
        0.0
    }
}

/// Moments in lab coordinates from moments in the coordinates of a frame with shear `s`
/// (`omega_k = v + s omega_h`): `m = T y`, `C = T C_y T^T`.
pub fn to_lab(mean: [f64; 4], cov: [[f64; 4]; 4], s: f64) -> ([f64; 4], [[f64; 4]; 4]) {
    sheared(mean, cov, s)
}

/// Moments in frame coordinates (`v = omega_k - s omega_h`) from lab moments.
pub fn to_frame(mean: [f64; 4], cov: [[f64; 4]; 4], s: f64) -> ([f64; 4], [[f64; 4]; 4]) {
    sheared(mean, cov, -s)
}

/// Moments under the map that adds `k omega_h` to the last coordinate.
fn sheared(mean: [f64; 4], cov: [[f64; 4]; 4], k: f64) -> ([f64; 4], [[f64; 4]; 4]) {
    if k == 0.0 {
        return (mean, cov);
    }
    let mut t = [[0.0; 4]; 4];
    for (a, row) in t.iter_mut().enumerate() {
        row[a] = 1.0;
    }
    t[3][2] = k;
    transform(&t, mean, cov)
}

fn transform(t: &[[f64; 4]; 4], m: [f64; 4], c: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut mo = [0.0; 4];
    let mut co = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            mo[i] += t[i][j] * m[j];
        }
    }
    for i in 0..4 {
        for j in 0..4 {
            let mut s = 0.0;
            for k in 0..4 {
                for l in 0..4 {
                    s += t[i][k] * c[k][l] * t[j][l];
                }
            }
            co[i][j] = s;
        }
    }
    (mo, co)
}

/// Choose the box for the next `horizon` seconds from the density's lab mean and
/// covariance.
///
/// In frame coordinates (shear from [`decorrelating_shear`] at the mean, or 0), axis `a`
/// gets `[min(m_a, m'_a) - span s_a, max(m_a, m'_a) + span s_a]`, where `m'` is the mean
/// carried along the noiseless flow for `horizon` (RK4) and `s_a` bounds the standard
/// deviation over the horizon: `sigma_theta + horizon sigma_omega` for the angles,
/// `sqrt(sigma_omega^2 + 2 D'_aa horizon)` for the velocities. Cell widths are clamped to
/// `[min_cell, max_cell]` about the box centre.
///
/// With the previous box `prev`, an axis keeps its width while the target width lies in
/// `[w / SHRINK, w]` and moves by a whole number of cells (so the remap along it is an
/// exact copy and adds no numerical diffusion); outside that range it is resized to
/// `GROW` times the target. Angle boxes are finally slid and clipped into the lab window
/// (their edges then are the window's outflow edges) or into `[-2 pi, 2 pi]` on the
/// circle.
pub fn choose_box(
    lab: &Grid,
    model: &dyn Model,
    mean: [f64; 4],
    cov: [[f64; 4]; 4],
    horizon: f64,
    params: &FrameParams,
    prev: Option<&FrameBox>,
) -> FrameBox {
    let s = if params.decorrelate && lab.dofs == Dofs::Two {
        decorrelating_shear(model, mean)
    } else {
        0.0
    };
    // The mean carried forward by the noiseless flow.
    let sub = 4usize;
    let mut x = mean;
    if horizon > 0.0 {
        for _ in 0..sub {
            x = crate::noiseless::rk4_step(model, x, horizon / sub as f64);
        }
    }
    let (m0, c) = to_frame(mean, cov, s);
    let (m1, _) = to_frame(x, cov, s);
    let dd = {
        let d = model.diffusion(mean);
        let sheared = shear_diffusion(d, s);
        [0.0, 0.0, sheared.d33, sheared.d44]
    };
    let sd = |a: usize| c[a][a].max(0.0).sqrt();
    let mut lo = [0.0; 4];
    let mut hi = [0.0; 4];
    for a in 0..4 {
        if lab.n[a] < 2 {
            lo[a] = lab.lo[a];
            hi[a] = lab.hi(axis(a));
            continue;
        }
        let sigma = if a < 2 {
            // The angle's rate is the lab velocity (omega_k, not the sheared v).
            sd(a) + horizon * cov[a + 2][a + 2].max(0.0).sqrt()
        } else {
            (sd(a) * sd(a) + 2.0 * dd[a] * horizon).sqrt()
        };
        let (a0, a1) = (m0[a].min(m1[a]), m0[a].max(m1[a]));
        let n = params.n[a] as f64;
        let clamp = |w: f64| w.clamp(params.min_cell[a] * n, params.max_cell[a] * n);
        let (l0, h0) = (a0 - params.span * sigma, a1 + params.span * sigma);
        let centre = 0.5 * (l0 + h0);
        let target = clamp(h0 - l0);
        let same_coords = a != 3 || prev.is_some_and(|p| p.kshear == s);
        let (mut l, mut h) = match prev {
            // Keep the previous cell width while the target lies within [1/SHRINK, 1]
            // of it, and move by whole cells: the remap is then an exact copy.
            Some(p)
                if same_coords
                    && target <= p.hi[a] - p.lo[a]
                    && target * SHRINK >= p.hi[a] - p.lo[a] =>
            {
                let d = (p.hi[a] - p.lo[a]) / n;
                let k = ((centre - 0.5 * (p.hi[a] - p.lo[a]) - p.lo[a]) / d).round();
                (p.lo[a] + k * d, p.hi[a] + k * d)
            }
            // Otherwise resize, with headroom so the next few updates keep the width.
            Some(_) => {
                let w = clamp(target * GROW);
                (centre - 0.5 * w, centre + 0.5 * w)
            }
            None => (centre - 0.5 * target, centre + 0.5 * target),
        };
        if !(l.is_finite() && h.is_finite()) {
            l = lab.lo[a];
            h = lab.hi(axis(a));
        }
        if a < 2 {
            let (wl, wh) = if lab.periodic[a] {
                (-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI)
            } else {
                (lab.lo[a], lab.hi(axis(a)))
            };
            // Keep the width where possible: slide into the window, then clip.
            if l < wl {
                h += wl - l;
                l = wl;
            }
            if h > wh {
                l -= h - wh;
                h = wh;
            }
            l = l.max(wl);
        }
        lo[a] = l;
        hi[a] = h;
    }
    FrameBox { lo, hi, kshear: s }
}

/// The first box: [`choose_box`] for the Gaussian `N(mean, diag(std^2))` over one
/// update interval of steps `dt`.
pub fn initial_box(
    lab: &Grid,
    model: &dyn Model,
    mean: [f64; 4],
    std: [f64; 4],
    dt: f64,
    params: &FrameParams,
) -> FrameBox {
    let mut cov = [[0.0; 4]; 4];
    for a in 0..4 {
        cov[a][a] = std[a] * std[a];
    }
    choose_box(
        lab,
        model,
        mean,
        cov,
        params.update_every as f64 * dt,
        params,
        None,
    )
}

/// Hysteresis of the box width: shrink only when the target is this factor narrower.
pub const SHRINK: f64 = 1.15;
/// Headroom of a resized box.
pub const GROW: f64 = 1.05;

/// `D' = T^-1 D T^-T` for `omega_k = v + s omega_h`.
pub fn shear_diffusion(d: VelDiffusion, s: f64) -> VelDiffusion {
    if s == 0.0 {
        return d;
    }
    VelDiffusion {
        d33: d.d33,
        d34: d.d34 - s * d.d33,
        d44: d.d44 - 2.0 * s * d.d34 + s * s * d.d33,
    }
}

/// A model seen in sheared velocity coordinates `y = (theta_h, theta_k, omega_h, v)`,
/// `omega_k = v + s omega_h`: drift `(a_3, a_4 - s a_3)` and diffusion
/// [`shear_diffusion`], both evaluated at the lab state. Its plane coefficients come
/// from the pointwise default of [`Model::fill_velocity_plane`], which reads the grid's
/// (sheared) coordinates.
pub struct ShearedModel {
    pub inner: Arc<dyn Model>,
    pub s: f64,
}

impl ShearedModel {
    fn lab(&self, y: [f64; 4]) -> [f64; 4] {
        [y[0], y[1], y[2], y[3] + self.s * y[2]]
    }
}

impl Model for ShearedModel {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn accel(&self, y: [f64; 4]) -> [f64; 2] {
        let a = self.inner.accel(self.lab(y));
        [a[0], a[1] - self.s * a[0]]
    }
    fn diffusion(&self, y: [f64; 4]) -> VelDiffusion {
        shear_diffusion(self.inner.diffusion(self.lab(y)), self.s)
    }
    fn diffusion_varies_with_velocity(&self) -> bool {
        self.inner.diffusion_varies_with_velocity()
    }
    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        self.inner
            .constant_diffusion()
            .map(|d| shear_diffusion(d, self.s))
    }
}

/// Remap a C-order array of cell averages from grid `from` to grid `to` (same
/// degrees of freedom; any cell counts, boxes and shears), one axis at a time:
/// `omega_h`, then the knee velocity (each `omega_h` line shifted by
/// `(s_from - s_to) omega_h` at its cell centre, which is second order in the
/// `omega_h` cell width), then `theta_h`, `theta_k` (the one-axis remap
/// [`regrid_lanes`]). Returns the new array and the mass (`sum p dV`) that fell outside
/// `to`.
pub fn remap_density(from: &Grid, to: &Grid, p: &[f64], positive: bool) -> (Vec<f64>, f64) {
    assert_eq!(p.len(), from.cells(), "remap_density: length");
    let mut cur = p.to_vec();
    let mut spare = Vec::new();
    let lost = remap_density_in_place(from, to, &mut cur, &mut spare, positive);
    (cur, lost)
}

/// [`remap_density`] on `p` in place (its length changes to `to.cells()`), with `spare`
/// as the second buffer: buffers kept across calls allocate (and page-fault) once.
pub fn remap_density_in_place(
    from: &Grid,
    to: &Grid,
    p: &mut Vec<f64>,
    spare: &mut Vec<f64>,
    positive: bool,
) -> f64 {
    assert_eq!(p.len(), from.cells(), "remap_density: length");
    let cur = p;
    let mut n = from.n;
    let mut lo = from.lo;
    let mut d = from.d;
    let mut lost = 0.0;
    let ds = from.kshear - to.kshear;
    for a in [2usize, 3, 0, 1] {
        let same = n[a] == to.n[a] && lo[a] == to.lo[a] && d[a] == to.d[a] && (a != 3 || ds == 0.0);
        if same {
            continue;
        }
        if n[a] == 1 && to.n[a] == 1 {
            continue;
        }
        let inner: usize = n[a + 1..].iter().product();
        let outer: usize = n[..a].iter().product();
        let src_line = |o: usize| -> Line {
            let mut l = Line {
                lo: lo[a],
                d: d[a],
                n: n[a],
            };
            if a == 3 && ds != 0.0 {
                // `o` runs over (theta_h, theta_k, omega_h); omega_h is already on `to`.
                let ih = o % n[2];
                let wh = to.lo[2] + (ih as f64 + 0.5) * to.d[2];
                l.lo += ds * wh;
            }
            l
        };
        let to_line = Line {
            lo: to.lo[a],
            d: to.d[a],
            n: to.n[a],
        };
        let (na, ma) = (n[a], to.n[a]);
        // Lines whose `outer` indices differ by a multiple of `period` share their
        // source line (the shear moves a knee-velocity line by its `omega_h`).
        let period = if a == 3 && ds != 0.0 { n[2] } else { 1 };
        let src = &*cur;
        spare.clear();
        spare.resize(outer * ma * inner, 0.0);
        let dst = SyncPtr(spare.as_mut_ptr());
        // Tasks of up to REMAP_LANES lines each (lines of one `outer` index, consecutive
        // lanes, so on the same source and destination lines), every task writing its own
        // lines: deterministic for any thread count. A task's lines are consecutive in the
        // density cell by cell, so they are remapped together ([`regrid_lanes`]) in
        // tiles `[cell][lane]` read and written a row of lanes at a time.
        let chunks = inner.div_ceil(REMAP_LANES);
        let lost_per_task: Vec<f64> = if inner == 1 {
            remap_contiguous_lines(
                src, outer, na, ma, &src_line, to_line, period, positive, dst,
            )
        } else {
            (0..outer * chunks)
                .into_par_iter()
                .map_init(Tiles::default, |t, task| {
                    let (o, c) = (task / chunks, task % chunks);
                    let (i0, i1) = (c * REMAP_LANES, ((c + 1) * REMAP_LANES).min(inner));
                    let nl = i1 - i0;
                    t.input.clear();
                    for j in 0..na {
                        let at = (o * na + j) * inner + i0;
                        t.input.extend_from_slice(&src[at..at + nl]);
                    }
                    t.regrid(nl, ma, src_line(o), to_line, positive);
                    for (j, row) in t.output.chunks_exact(nl).enumerate() {
                        // SAFETY: indices (o, j, i0..i1) belong to this task's lines only,
                        // and lie inside `spare` (`outer * ma * inner` values).
                        unsafe {
                            let at = dst.get().add((o * ma + j) * inner + i0);
                            std::ptr::copy_nonoverlapping(row.as_ptr(), at, nl);
                        }
                    }
                    // The lines' losses in lane order, as they were added line by line.
                    let mut lost = 0.0;
                    for &v in t.lost.iter() {
                        lost += v;
                    }
                    lost
                })
                .collect()
        };
        let lost_a: f64 = lost_per_task.iter().sum();
        let other: f64 = (0..4).filter(|&b| b != a).map(|b| d[b]).product();
        lost += lost_a * other;
        n[a] = ma;
        lo[a] = to.lo[a];
        d[a] = to.d[a];
        std::mem::swap(cur, spare);
    }
    lost
}

/// Lines the frame change remaps together (one task's lanes).
const REMAP_LANES: usize = 64;

/// The remap of [`remap_density_in_place`] along the innermost axis, whose lines are
/// contiguous: lines `o = b period + r` (one `r`, consecutive `b`) share their source
/// line (`src_line(o)`) and are remapped together, [`REMAP_LANES`] at a time, through
/// tiles `[cell][lane]` ([`regrid_lanes`]). Returns each line's lost mass by `outer`
/// index, as a task of that line alone would have returned it (`0.0 + lost`), so that
/// their sum in index order is the one-line-per-task sum.
#[allow(clippy::too_many_arguments)]
fn remap_contiguous_lines(
    src: &[f64],
    outer: usize,
    na: usize,
    ma: usize,
    src_line: &(dyn Fn(usize) -> Line + Sync),
    to_line: Line,
    period: usize,
    positive: bool,
    dst: SyncPtr,
) -> Vec<f64> {
    let per = outer / period;
    let chunks = per.div_ceil(REMAP_LANES);
    let mut lost = vec![0.0; outer];
    let lost_at = SyncPtr(lost.as_mut_ptr());
    (0..period * chunks)
        .into_par_iter()
        .for_each_init(Tiles::default, |t, task| {
            let (r, c) = (task / chunks, task % chunks);
            let (b0, b1) = (c * REMAP_LANES, ((c + 1) * REMAP_LANES).min(per));
            let nl = b1 - b0;
            let line = |l: usize| (b0 + l) * period + r;
            t.input.clear();
            t.input.resize(na * nl, 0.0);
            for l in 0..nl {
                let o = line(l);
                for (j, &v) in src[o * na..(o + 1) * na].iter().enumerate() {
                    t.input[j * nl + l] = v;
                }
            }
            t.regrid(nl, ma, src_line(line(0)), to_line, positive);
            for (l, &v) in t.lost.iter().enumerate() {
                let o = line(l);
                // SAFETY: line `o` belongs to this task only: its `ma` values of `dst`
                // (`outer * ma` long) and its entry of `lost` (`outer` long).
                unsafe {
                    let d = dst.get().add(o * ma);
                    for j in 0..ma {
                        *d.add(j) = t.output[j * nl + l];
                    }
                    *lost_at.get().add(o) = 0.0 + v;
                }
            }
        });
    lost
}

/// Lines remapped together by one task of the frame change: read into `input`
/// (`[cell][lane]`), remapped into `output` with their losses in `lost`.
#[derive(Default)]
struct Tiles {
    work: RegridWork,
    input: Vec<f64>,
    output: Vec<f64>,
    lost: Vec<f64>,
}

impl Tiles {
    /// [`regrid_lanes`] of the `nl` lines in `input` onto `ma` cells of `to`.
    fn regrid(&mut self, nl: usize, ma: usize, from: Line, to: Line, positive: bool) {
        self.output.clear();
        self.output.resize(ma * nl, 0.0);
        self.lost.clear();
        self.lost.resize(nl, 0.0);
        let (input, output, lost) = (&self.input, &mut self.output, &mut self.lost);
        regrid_lanes(input, nl, from, output, to, positive, &mut self.work, lost);
    }
}

/// Marginals and moments of a frame's density as the lab sees them: moments taken in the
/// frame and transformed ([`to_lab`]); the marginals `p_theta`, `p_theta_h`, `p_theta_k`,
/// `p_omega` remapped conservatively onto the axes of `lab` ([`remap_density`], the
/// velocity marginal through the shear).
pub fn observables_to_lab(frame: &Grid, lab: &Grid, obs: &Observables) -> Observables {
    let (mean, cov) = to_lab(obs.mean, obs.cov, frame.kshear);
    let sub = |g: &Grid, keep: [bool; 4]| -> Grid {
        let mut s = g.clone();
        for a in 0..4 {
            if !keep[a] {
                s.n[a] = 1;
                s.lo[a] = -0.5;
                s.d[a] = 1.0;
            }
        }
        if !keep[2] || !keep[3] {
            s.kshear = 0.0;
        }
        s
    };
    let map = |keep: [bool; 4], m: &[f64]| -> Vec<f64> {
        remap_density(&sub(frame, keep), &sub(lab, keep), m, true).0
    };
    Observables {
        p_theta: map([true, true, false, false], &obs.p_theta),
        p_theta_h: map([true, false, false, false], &obs.p_theta_h),
        p_theta_k: map([false, true, false, false], &obs.p_theta_k),
        p_omega: map([false, false, true, true], &obs.p_omega),
        mass: obs.mass,
        mean,
        cov,
    }
}

/// Cells per standard deviation of the initial Gaussian along each axis, on the grid the
/// solve starts on (the fixed grid, or the moving frame's first box); `inf` on a dummy
/// axis.
pub fn cells_per_std(problem: &crate::problem::Problem) -> [f64; 4] {
    let lab = &problem.grid;
    let d = match &problem.frame {
        None => lab.d,
        Some(fp) => {
            initial_box(
                lab,
                &*problem.model,
                problem.initial_mean,
                problem.initial_std,
                problem.dt,
                fp,
            )
            .grid(lab, fp.n)
            .d
        }
    };
    let mut out = [f64::INFINITY; 4];
    for a in 0..4 {
        if lab.n[a] > 1 {
            // The knee velocity of a sheared frame: the std of v = omega_k - s omega_h.
            let sd = match problem.frame {
                Some(fp) if a == 3 && fp.decorrelate && lab.dofs == Dofs::Two => {
                    let s = decorrelating_shear(&*problem.model, problem.initial_mean);
                    (problem.initial_std[3].powi(2) + s * s * problem.initial_std[2].powi(2)).sqrt()
                }
                _ => problem.initial_std[a],
            };
            out[a] = sd / d[a];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{remap_density_in_place, REMAP_LANES};
    use crate::grid::{Axis, Grid};
    use crate::operator::regrid::{regrid_line, Line, RegridWork};

    /// The frame change written line by line: every line gathered on its own and remapped
    /// by [`regrid_line`], the losses added per task of up to `REMAP_LANES` consecutive
    /// lanes of one `outer` index, then over the tasks in order. The reference the tiled
    /// and lane remaps are held to.
    fn reference(from: &Grid, to: &Grid, p: &[f64], positive: bool) -> (Vec<f64>, f64) {
        let mut cur = p.to_vec();
        let (mut n, mut lo, mut d) = (from.n, from.lo, from.d);
        let ds = from.kshear - to.kshear;
        let mut lost = 0.0;
        let mut w = RegridWork::default();
        for a in [2usize, 3, 0, 1] {
            let same =
                n[a] == to.n[a] && lo[a] == to.lo[a] && d[a] == to.d[a] && (a != 3 || ds == 0.0);
            if same || (n[a] == 1 && to.n[a] == 1) {
                continue;
            }
            let inner: usize = n[a + 1..].iter().product();
            let outer: usize = n[..a].iter().product();
            let (na, ma) = (n[a], to.n[a]);
            let to_line = Line {
                lo: to.lo[a],
                d: to.d[a],
                n: ma,
            };
            let mut next = vec![0.0; outer * ma * inner];
            let mut tasks = Vec::new();
            for o in 0..outer {
                let mut from_line = Line {
                    lo: lo[a],
                    d: d[a],
                    n: na,
                };
                if a == 3 && ds != 0.0 {
                    let ih = o % n[2];
                    from_line.lo += ds * (to.lo[2] + (ih as f64 + 0.5) * to.d[2]);
                }
                for c in 0..inner.div_ceil(REMAP_LANES) {
                    let mut task = 0.0;
                    for i in c * REMAP_LANES..((c + 1) * REMAP_LANES).min(inner) {
                        let line: Vec<f64> =
                            (0..na).map(|j| cur[(o * na + j) * inner + i]).collect();
                        let mut out = vec![0.0; ma];
                        task += regrid_line(&line, from_line, &mut out, to_line, positive, &mut w);
                        for (j, v) in out.into_iter().enumerate() {
                            next[(o * ma + j) * inner + i] = v;
                        }
                    }
                    tasks.push(task);
                }
            }
            let lost_a: f64 = tasks.iter().sum();
            let other: f64 = (0..4).filter(|&b| b != a).map(|b| d[b]).product();
            lost += lost_a * other;
            (n[a], lo[a], d[a]) = (ma, to.lo[a], to.d[a]);
            cur = next;
        }
        (cur, lost)
    }

    /// The frame change is the line-by-line reference bit for bit, the lost mass too:
    /// a shift of every axis by a fraction of a cell with new widths and cell counts,
    /// a knee-velocity shear (its lines grouped by `omega_h` cell), more than 64 lanes
    /// on the outer axes (several tiles), a whole-cell shift (the exact copies); positive
    /// and signed remaps, with empty and negative cells.
    #[test]
    fn frame_change_is_the_line_by_line_remap() {
        let from = Grid::two_dof([7, 6, 9, 11], [-1.5, 5.5], [-6.5, 8.0])
            .unwrap()
            .with_angle_window(Axis::ThetaH, [-0.5, 0.8], "h")
            .unwrap()
            .with_angle_window(Axis::ThetaK, [-0.3, 1.5], "k")
            .unwrap();
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let p: Vec<f64> = (0..from.cells())
            .map(|i| {
                seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                match i % 13 {
                    0 => 0.0,
                    5 => -0.05 * u,
                    _ => u,
                }
            })
            .collect();
        let mut moved = from.clone();
        for a in 0..4 {
            moved.lo[a] += 0.37 * from.d[a];
            moved.d[a] *= 0.97;
        }
        moved.n[1] = 7;
        moved.kshear = 0.05;
        let mut whole = from.clone();
        whole.lo[2] += 2.0 * from.d[2];
        whole.lo[0] -= from.d[0];
        for to in [moved, whole] {
            for positive in [true, false] {
                let (want, want_lost) = reference(&from, &to, &p, positive);
                let (mut got, mut spare) = (p.clone(), Vec::new());
                let lost = remap_density_in_place(&from, &to, &mut got, &mut spare, positive);
                assert_eq!(got.len(), want.len());
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(g.to_bits(), w.to_bits(), "cell {k}, positive {positive}");
                }
                assert_eq!(
                    lost.to_bits(),
                    want_lost.to_bits(),
                    "lost, positive {positive}"
                );
            }
        }
    }
}
