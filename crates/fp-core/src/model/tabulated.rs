//! A trained Neural SDE with its networks tabulated on a lattice of nodes over the
//! grid's box and interpolated multilinearly (`model.tabulate = [n_h, n_k, n_wh, n_wk]`).
//!
//! **Fields.** The learned drift correction `c(x) = g(z) s_a ⊙ N_a(z)` and the velocity
//! diffusion `D(x)` of [`NeuralSdeModel`] are evaluated once at the nodes
//! `x_i = lo + i (hi - lo) / (n - 1)`, `i = -1..=n`, of each axis of the box
//! `[lo, hi]` (the config's angle windows and velocity walls, the domain every Monte
//! Carlo path and every Fokker–Planck cell lives in), with one node beyond each end so
//! that the stage points of a step at a wall stay in the table. Between nodes
//!
//! ```text
//! c~(x) = sum_corners w_corner(x) c(x_corner),    w = prod_axes (1 - s_a) or s_a,
//! D~(x) = sum_corners w_corner(x) D(x_corner),    s_a = fractional position in the cell,
//! a~(x) = a_prior(x; u) + c~(x)
//! ```
//!
//! The pendulum prior `a_prior` is evaluated exactly (its knee damping switches with the
//! sign of the knee velocity, which a tabulation would smear), and so is the network at
//! any state beyond the outer nodes. The weights are non-negative and sum to 1, so the
//! interpolant lies between its corner values (no overshoot: the stability property of
//! an interpolation), and `D~` is a convex combination of positive semi-definite
//! matrices and stays positive semi-definite. The 16 products of `c~` are summed in one
//! fixed tree (`corner_tree`; with AVX2 two corners to a register, the same sums). `D~`
//! is summed over the four angle corners first, for each velocity corner, and then over
//! the velocity corners, each sum in one fixed order (`sum4_lanes`): the angle sums
//! depend only on the angles and the cell, so a batch reuses them for the next state
//! when it has the same angles in the same cell (the Monte Carlo's support states, side
//! by side, and a velocity plane: 4 corner values instead of 16). Four such states with
//! their velocities in one cell are interpolated together with AVX2, one state per lane
//! (the support states around one point). Either way a value does not depend on the
//! caller, the batch or the vector width.
//!
//! **Error.** Multilinear interpolation is second order in the node spacing `h_a`:
//! `|f~ - f| <= 1/8 sum_a h_a^2 max |d^2 f / d x_a^2|` for a field with bounded second
//! derivatives (the networks are `tanh` MLPs, the gate is `C^1`). The build measures the
//! error against the networks at 4096 points of a low-discrepancy sequence in the box and
//! reports it ([`TabulationReport`], written to `summary.json`); halving the spacing
//! divides it by about 4 (tested).
//!
//! **Cost.** 48 bytes a node (the two correction values, and the three diffusion values
//! padded to four for one vector load), so 32 nodes per axis (34^4 with the outer ones)
//! take 64 MB, and one network evaluation per node at build (batched, in parallel);
//! then an evaluation is at most 16 weighted corner values. For the Monte Carlo of a
//! velocity-dependent diffusion (the weak order-2 step evaluates `D` at nine states per
//! step) this replaces most of the networks' cost. Reference for the interpolation
//! bound: C. de Boor, *A Practical Guide to Splines*, Springer 2001, ch. II and XVII
//! (tensor-product linear interpolation).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::mlp::NeuralSdeModel;
use super::{Model, VelDiffusion};
use crate::error::{FpError, Result};
use crate::grid::{Axis, Grid};

/// Largest number of nodes per axis accepted in `model.tabulate`.
pub const MAX_NODES_PER_AXIS: usize = 1024;

/// The memory a table may take where the machine's cannot be read (16 GiB).
const UNKNOWN_MEMORY_BYTES: u64 = 16 << 30;

/// Points at which the build measures the interpolation error.
pub const ERROR_SAMPLES: usize = 4096;

/// What the tabulation is and how far it is from the networks, measured at build.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TabulationReport {
    /// Nodes per axis `(theta_h, theta_k, omega_h, omega_k)` over the box (the lattice
    /// has one more beyond each end).
    pub nodes: [usize; 4],
    /// The box: the grid's, from the lowest to the highest of those nodes.
    pub lo: [f64; 4],
    pub hi: [f64; 4],
    /// Points of the error measurement ([`ERROR_SAMPLES`]).
    pub samples: usize,
    /// Largest `|c~ - c|` over the samples and both components, rad/s².
    pub max_accel_error: f64,
    /// Largest `|c|` over the samples, rad/s² (the scale of the error above).
    pub accel_scale: f64,
    /// Largest `|D~ - D|` over the samples and the three entries, rad²/s³.
    pub max_diffusion_error: f64,
    /// Largest `|D|` entry over the samples, rad²/s³.
    pub diffusion_scale: f64,
}

impl TabulationReport {
    /// One line for a run's report: the lattice and the measured errors.
    pub fn describe(&self) -> String {
        let n = self.nodes;
        format!(
            "networks tabulated on {}x{}x{}x{} nodes: largest interpolation error at {} \
             points {:.3e} rad/s^2 in the drift correction (of {:.3e}), {:.3e} rad^2/s^3 in \
             D (of {:.3e})",
            n[0],
            n[1],
            n[2],
            n[3],
            self.samples,
            self.max_accel_error,
            self.accel_scale,
            self.max_diffusion_error,
            self.diffusion_scale
        )
    }
}

/// The node lattice: axis `a` has `n[a]` nodes from `lo[a]` to `hi[a]`.
#[derive(Debug, Clone)]
struct Lattice {
    lo: [f64; 4],
    hi: [f64; 4],
    /// `(n - 1) / (hi - lo)`: nodes per unit length.
    inv: [f64; 4],
    n: [usize; 4],
    /// Offsets of the 16 corners of a cell from its lowest node, corner bit `a` set for
    /// the upper node along axis `a`.
    corners: [usize; 16],
    /// `n - 1`, `n - 2` and the flat-index strides, as doubles (exact integers), for the
    /// vector [`locate_axes`](Self::locate_axes).
    top: [f64; 4],
    #[cfg_attr(
        not(all(target_arch = "x86_64", target_feature = "avx2")),
        allow(dead_code)
    )]
    last_cell: [f64; 4],
    #[cfg_attr(
        not(all(target_arch = "x86_64", target_feature = "avx2")),
        allow(dead_code)
    )]
    stride_f: [f64; 4],
}

impl Lattice {
    fn new(lo: [f64; 4], hi: [f64; 4], n: [usize; 4]) -> Self {
        let stride = [n[1] * n[2] * n[3], n[2] * n[3], n[3], 1];
        let corners =
            std::array::from_fn(|c| (0..4).filter(|a| c >> a & 1 == 1).map(|a| stride[a]).sum());
        Lattice {
            lo,
            hi,
            inv: std::array::from_fn(|a| (n[a] - 1) as f64 / (hi[a] - lo[a])),
            n,
            corners,
            top: std::array::from_fn(|a| (n[a] - 1) as f64),
            last_cell: std::array::from_fn(|a| (n[a] - 2) as f64),
            stride_f: stride.map(|v| v as f64),
        }
    }

    fn len(&self) -> usize {
        self.n.iter().product()
    }

    /// Coordinate of node `i` along axis `a` (the last node is `hi` exactly).
    fn coord(&self, a: usize, i: usize) -> f64 {
        if i + 1 == self.n[a] {
            self.hi[a]
        } else {
            self.lo[a] + i as f64 * (self.hi[a] - self.lo[a]) / (self.n[a] - 1) as f64
        }
    }

    /// The state of flat node index `k`.
    fn node(&self, mut k: usize) -> [f64; 4] {
        let mut idx = [0; 4];
        for a in (0..4).rev() {
            idx[a] = k % self.n[a];
            k /= self.n[a];
        }
        std::array::from_fn(|a| self.coord(a, idx[a]))
    }

    /// The lowest node of the cell holding `x` and the 16 corner weights, or `None`
    /// when `x` is outside the box (or NaN): [`locate_axes`](Self::locate_axes), then
    /// corner `c`'s weight `lo01[c & 3] lo23[c >> 2]` (the tests' reference for the
    /// interpolation routines).
    #[cfg(test)]
    fn locate(&self, x: [f64; 4]) -> Option<(usize, [f64; 16])> {
        let (base, lo01, lo23) = self.locate_axes(x)?;
        Some((base, corner_weights(&lo01, &lo23)))
    }

    /// The lowest node of the cell holding `x`, the products of the angle weights
    /// `lo01 = ((1 - w0)(1 - w1), w0 (1 - w1), (1 - w0) w1, w0 w1)` and of the velocity
    /// weights `lo23` (the same with `w2`, `w3`), or `None` when `x` is outside the box
    /// (or NaN): the four axes in one AVX2 register where it is compiled in, bitwise the
    /// same as [`locate_axes_portable`](Self::locate_axes_portable).
    #[inline(always)]
    fn locate_axes(&self, x: [f64; 4]) -> Option<(usize, [f64; 4], [f64; 4])> {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        {
            self.locate_axes_avx2(x)
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        self.locate_axes_portable(x)
    }

    /// [`locate_axes`](Self::locate_axes) with the same operations on the four axes at
    /// once ([`cell_lanes`], one axis a lane), then the products of `1 - w` and `w` (each
    /// the same IEEE operation on the same operands as the portable loop, so the same
    /// bits). The flat index is the dot product of the cells with the strides, exact in
    /// doubles.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn locate_axes_avx2(&self, x: [f64; 4]) -> Option<(usize, [f64; 4], [f64; 4])> {
        use std::arch::x86_64::*;
        let (mut l01, mut l23) = ([0.0; 4], [0.0; 4]);
        // SAFETY: AVX2 is compiled in (the `cfg` above); every load and store is of a
        // four-double array.
        let base = unsafe {
            let ld = |v: &[f64; 4]| _mm256_loadu_pd(v.as_ptr());
            let CellLanes {
                inside,
                cell,
                w,
                om,
            } = cell_lanes(
                ld(&x),
                ld(&self.lo),
                ld(&self.inv),
                ld(&self.top),
                ld(&self.last_cell),
            );
            if _mm256_movemask_pd(inside) != 0b1111 {
                return None;
            }
            // t = (om0, w0, om2, w2), u = (om1, w1, om3, w3).
            let t = _mm256_unpacklo_pd(om, w);
            let u = _mm256_unpackhi_pd(om, w);
            // lo01 = (om0 om1, w0 om1, om0 w1, w0 w1), lo23 likewise for axes 2, 3.
            let lo01 = _mm256_mul_pd(
                _mm256_permute2f128_pd::<0x00>(t, t),
                _mm256_permute4x64_pd::<0b01_01_00_00>(u),
            );
            let lo23 = _mm256_mul_pd(
                _mm256_permute2f128_pd::<0x11>(t, t),
                _mm256_permute4x64_pd::<0b11_11_10_10>(u),
            );
            _mm256_storeu_pd(l01.as_mut_ptr(), lo01);
            _mm256_storeu_pd(l23.as_mut_ptr(), lo23);
            let idx = _mm256_mul_pd(cell, ld(&self.stride_f));
            let pair = _mm_add_pd(_mm256_castpd256_pd128(idx), _mm256_extractf128_pd::<1>(idx));
            _mm_cvtsd_f64(_mm_add_sd(pair, _mm_unpackhi_pd(pair, pair)))
        };
        // SAFETY: `base` is the dot product of cells in `0..n - 1` with the strides: an
        // exact non-negative integer below the node count, which fits an `i64`.
        Some((unsafe { base.to_int_unchecked::<i64>() } as usize, l01, l23))
    }

    /// The portable [`locate_axes`](Self::locate_axes).
    #[inline(always)]
    #[cfg_attr(
        all(target_arch = "x86_64", target_feature = "avx2", not(test)),
        allow(dead_code)
    )]
    fn locate_axes_portable(&self, x: [f64; 4]) -> Option<(usize, [f64; 4], [f64; 4])> {
        let mut base = 0;
        let mut w = [0.0; 4];
        for a in 0..4 {
            let s = (x[a] - self.lo[a]) * self.inv[a];
            if !((s >= 0.0) & (s <= self.top[a])) {
                return None;
            }
            // SAFETY: `0 <= s <= n - 1 <= MAX_NODES_PER_AXIS` here, so the truncation
            // fits an `i32` (no saturation code needed).
            let i = (unsafe { s.to_int_unchecked::<i32>() } as usize).min(self.n[a] - 2);
            w[a] = s - i as f64;
            base = base * self.n[a] + i;
        }
        // `base` is now the flat index ((i0 n1 + i1) n2 + i2) n3 + i3 of the lowest node.
        let lo01 = [
            (1.0 - w[0]) * (1.0 - w[1]),
            w[0] * (1.0 - w[1]),
            (1.0 - w[0]) * w[1],
            w[0] * w[1],
        ];
        let lo23 = [
            (1.0 - w[2]) * (1.0 - w[3]),
            w[2] * (1.0 - w[3]),
            (1.0 - w[2]) * w[3],
            w[2] * w[3],
        ];
        Some((base, lo01, lo23))
    }

    /// The four-value table `f` at the cell with lowest node `base`, summed over the
    /// angle corners first: for each velocity corner `v` (corner bits 2, 3),
    /// `S_v = (lo01[0] f_(0,v) + lo01[1] f_(1,v)) + (lo01[2] f_(2,v) + lo01[3] f_(3,v))`.
    /// One AVX register per corner where AVX is compiled in (the same products and sums
    /// as the lane loops, so the same bits).
    #[inline(always)]
    fn angle_sums(&self, f: &[[f64; 4]], base: usize, lo01: &[f64; 4]) -> [[f64; 4]; 4] {
        let cell = &f[base..=base + self.corners[15]];
        // SAFETY: `corners[c] <= corners[15]` and `cell` has `corners[15] + 1` entries.
        let at = |c: usize| unsafe { cell.get_unchecked(self.corners[c]) };
        let mut out = [[0.0; 4]; 4];
        for (v, o) in out.iter_mut().enumerate() {
            *o = sum4_lanes(|a| (lo01[a], at(a + 4 * v)));
        }
        out
    }

    /// `sum_c w_c f(base + corner_c)` in [`corner_tree`]'s order, one corner's product
    /// `scaled(w_c, f_corner)` in the caller's representation (an array, or a vector
    /// register of the same lanes: the same products and sums, so the same bits). `f` has
    /// one entry per node and `base` is a cell's lowest node from
    /// [`locate_axes`](Self::locate_axes).
    #[inline(always)]
    fn corner_sum<const K: usize, V: Copy>(
        &self,
        f: &[[f64; K]],
        base: usize,
        w: &[f64; 16],
        scaled: impl Fn(f64, &[f64; K]) -> V,
        add: impl Fn(V, V) -> V,
    ) -> V {
        // One check for the cell's highest corner instead of one per corner: every other
        // corner offset is smaller.
        let cell = &f[base..=base + self.corners[15]];
        corner_tree(
            |c| {
                // SAFETY: `corners[c] <= corners[15]` (a sum of a subset of the
                // strides), and `cell` has `corners[15] + 1` entries.
                scaled(w[c], unsafe { cell.get_unchecked(self.corners[c]) })
            },
            add,
        )
    }

    /// [`corner_sum`](Self::corner_sum) lane by lane: the portable interpolation (x86_64
    /// builds use [`interp2`](Self::interp2)'s SSE2 form).
    #[inline(always)]
    #[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
    fn interp<const K: usize>(&self, f: &[[f64; K]], base: usize, w: &[f64; 16]) -> [f64; K] {
        self.corner_sum(
            f,
            base,
            w,
            |wc, v| {
                let mut out = [0.0; K];
                for k in 0..K {
                    out[k] = wc * v[k];
                }
                out
            },
            |mut a, b| {
                for k in 0..K {
                    a[k] += b[k];
                }
                a
            },
        )
    }

    /// [`interp`](Self::interp) of a two-value table in one SSE2 register on x86_64.
    #[inline(always)]
    #[cfg_attr(
        all(target_arch = "x86_64", target_feature = "avx2", not(test)),
        allow(dead_code)
    )]
    fn interp2(&self, f: &[[f64; 2]], base: usize, w: &[f64; 16]) -> [f64; 2] {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{
                _mm_add_pd, _mm_loadu_pd, _mm_mul_pd, _mm_set1_pd, _mm_storeu_pd,
            };
            let mut out = [0.0; 2];
            // SAFETY: SSE2 is part of x86_64; each load reads the two doubles of a
            // `[f64; 2]`, the store writes the two of `out`.
            unsafe {
                let sum = self.corner_sum(
                    f,
                    base,
                    w,
                    |wc, v| _mm_mul_pd(_mm_set1_pd(wc), _mm_loadu_pd(v.as_ptr())),
                    |a, b| _mm_add_pd(a, b),
                );
                _mm_storeu_pd(out.as_mut_ptr(), sum);
            }
            out
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.interp(f, base, w)
    }

    /// [`interp2`](Self::interp2) from the two weight products of
    /// [`locate_axes`](Self::locate_axes), two corners per AVX register: corner `c` and
    /// `c + 8` (its upper neighbour along the last axis, stride 1) are four consecutive
    /// doubles, one load. Their weights `lo01[c & 3] lo23[c >> 2]` and
    /// `lo01[c & 3] lo23[(c >> 2) + 2]` are the corner weights ([`corner_weights`]),
    /// and the sums are [`corner_tree`]'s (`q(c) = p(c) + p(c + 8)`, then
    /// `(q0 + q4) + (q2 + q6)` and `(q1 + q5) + (q3 + q7)` side by side), so the same
    /// bits as the portable [`interp`](Self::interp) with half the loads and products.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn interp2_pairs(
        &self,
        f: &[[f64; 2]],
        base: usize,
        lo01: &[f64; 4],
        lo23: &[f64; 4],
    ) -> [f64; 2] {
        use std::arch::x86_64::*;
        debug_assert!((0..8).all(|c| self.corners[c] + 1 == self.corners[c + 8]));
        let cell = &f[base..=base + self.corners[15]];
        let mut out = [0.0; 2];
        // SAFETY: AVX2 is compiled in (the `cfg` above). `corners[c] + 1 = corners[c + 8]
        // <= corners[15]` for `c < 8`, so each load reads the two `[f64; 2]` entries at
        // `corners[c]` and `corners[c + 8]` of `cell`; the weight loads read four-double
        // arrays and the store writes the two doubles of `out`.
        unsafe {
            let l23 = _mm256_loadu_pd(lo23.as_ptr());
            // `(lo23[j], lo23[j], lo23[j + 2], lo23[j + 2])` for j = 0, 1.
            let z = [
                _mm256_permute4x64_pd::<0b10_10_00_00>(l23),
                _mm256_permute4x64_pd::<0b11_11_01_01>(l23),
            ];
            // `(p(c), p(c + 8))` for c < 8.
            let pair = |c: usize| {
                let w = _mm256_mul_pd(_mm256_broadcast_sd(&lo01[c & 3]), z[c >> 2]);
                let v = _mm256_loadu_pd(cell.get_unchecked(self.corners[c]).as_ptr());
                _mm256_mul_pd(w, v)
            };
            // `(q(c), q(c + 1))`.
            let q = |c: usize| {
                let (a, b) = (pair(c), pair(c + 1));
                _mm256_add_pd(
                    _mm256_permute2f128_pd::<0x20>(a, b),
                    _mm256_permute2f128_pd::<0x31>(a, b),
                )
            };
            let halves = _mm256_add_pd(_mm256_add_pd(q(0), q(4)), _mm256_add_pd(q(2), q(6)));
            let sum = _mm_add_pd(
                _mm256_castpd256_pd128(halves),
                _mm256_extractf128_pd::<1>(halves),
            );
            _mm_storeu_pd(out.as_mut_ptr(), sum);
        }
        out
    }
}

/// The steps of a locate along each lane: `s = (x - lo) inv`, whether `0 <= s <= top`
/// (all bits of the lane set), the cell `min(trunc s, last_cell)`, `w = s - cell` and
/// `om = 1 - w`. One axis a lane in [`Lattice::locate_axes_avx2`], one state a lane along
/// one velocity axis in [`TabulatedNeuralSde::table_diffusion4`]: the same operations
/// either way, so the same bits.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
struct CellLanes {
    inside: std::arch::x86_64::__m256d,
    cell: std::arch::x86_64::__m256d,
    w: std::arch::x86_64::__m256d,
    om: std::arch::x86_64::__m256d,
}

/// [`CellLanes`] of `x`.
///
/// # Safety
/// AVX2 must be available (it is compiled in where this exists).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
unsafe fn cell_lanes(
    x: std::arch::x86_64::__m256d,
    lo: std::arch::x86_64::__m256d,
    inv: std::arch::x86_64::__m256d,
    top: std::arch::x86_64::__m256d,
    last_cell: std::arch::x86_64::__m256d,
) -> CellLanes {
    use std::arch::x86_64::*;
    let s = _mm256_mul_pd(_mm256_sub_pd(x, lo), inv);
    let inside = _mm256_and_pd(
        _mm256_cmp_pd::<_CMP_GE_OQ>(s, _mm256_setzero_pd()),
        _mm256_cmp_pd::<_CMP_LE_OQ>(s, top),
    );
    let cell = _mm256_min_pd(
        _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(s),
        last_cell,
    );
    let w = _mm256_sub_pd(s, cell);
    let om = _mm256_sub_pd(_mm256_set1_pd(1.0), w);
    CellLanes {
        inside,
        cell,
        w,
        om,
    }
}

/// The 16 corner weights `lo01[c & 3] lo23[c >> 2]` from the axis products of
/// [`Lattice::locate_axes`].
#[inline(always)]
#[cfg_attr(
    all(target_arch = "x86_64", target_feature = "avx2", not(test)),
    allow(dead_code)
)]
fn corner_weights(lo01: &[f64; 4], lo23: &[f64; 4]) -> [f64; 16] {
    let mut wc = [0.0; 16];
    for (j, b) in lo23.iter().enumerate() {
        for (a, l) in lo01.iter().enumerate() {
            wc[4 * j + a] = l * b;
        }
    }
    wc
}

/// `sum_c p(c)` over the 16 corners as the balanced tree `c + (c + 8)`, then `+ 4`, `+ 2`,
/// `+ 1`, written out so that at most a few partial sums are live at a time (a vector of
/// sixteen products would not fit in the registers). Every interpolation routine sums in
/// this one order.
#[inline(always)]
fn corner_tree<T: Copy>(p: impl Fn(usize) -> T, add: impl Fn(T, T) -> T) -> T {
    let q = |c: usize| add(p(c), p(c + 8));
    let left = add(add(q(0), q(4)), add(q(2), q(6)));
    let right = add(add(q(1), q(5)), add(q(3), q(7)));
    add(left, right)
}

/// `(w0 f0 + w1 f1) + (w2 f2 + w3 f3)` over four lanes, `t(i) = (w_i, f_i)`: the order of
/// both sums of the angle-first interpolation ([`Lattice::angle_sums`] and the velocity
/// sum of [`TabulatedNeuralSde`]'s `D`). One AVX register where AVX is compiled in.
#[inline(always)]
fn sum4_lanes<'a>(t: impl Fn(usize) -> (f64, &'a [f64; 4])) -> [f64; 4] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    {
        use std::arch::x86_64::{
            _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_storeu_pd,
        };
        let mut out = [0.0; 4];
        // SAFETY: AVX is compiled in (the `cfg` above); each load reads the four doubles
        // of a `[f64; 4]`, the store writes the four of `out`.
        unsafe {
            let p = |i: usize| {
                let (w, f) = t(i);
                _mm256_mul_pd(_mm256_set1_pd(w), _mm256_loadu_pd(f.as_ptr()))
            };
            let sum = _mm256_add_pd(_mm256_add_pd(p(0), p(1)), _mm256_add_pd(p(2), p(3)));
            _mm256_storeu_pd(out.as_mut_ptr(), sum);
        }
        out
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
    sum4_portable(t)
}

/// The portable [`sum4_lanes`].
#[inline(always)]
#[cfg_attr(
    all(target_arch = "x86_64", target_feature = "avx", not(test)),
    allow(dead_code)
)]
fn sum4_portable<'a>(t: impl Fn(usize) -> (f64, &'a [f64; 4])) -> [f64; 4] {
    let p = |i: usize| {
        let (w, f) = t(i);
        f.map(|v| w * v)
    };
    let (a, b, c, d) = (p(0), p(1), p(2), p(3));
    std::array::from_fn(|k| (a[k] + b[k]) + (c[k] + d[k]))
}

/// The Neural SDE with tabulated networks (module docs).
#[derive(Debug, Clone)]
pub struct TabulatedNeuralSde {
    net: NeuralSdeModel,
    lattice: Lattice,
    /// `c` at each node.
    corr: Vec<[f64; 2]>,
    /// `(D33, D34, D44, 0)` at each node: four lanes, one vector load and multiply-add
    /// per corner.
    diff: Vec<[f64; 4]>,
    report: TabulationReport,
}

/// States per batched network call of the build.
const BUILD_BATCH: usize = 256;

impl TabulatedNeuralSde {
    /// Bytes the tables of `n` nodes per axis take (with the node beyond each end).
    pub fn bytes(n: [usize; 4]) -> u64 {
        48 * n.iter().map(|&v| v as u64 + 2).product::<u64>()
    }

    /// Check `model.tabulate` (four node counts in `2..=MAX_NODES_PER_AXIS`).
    pub fn check_nodes(n: &[usize]) -> Result<[usize; 4]> {
        let ok = n.len() == 4 && n.iter().all(|&v| (2..=MAX_NODES_PER_AXIS).contains(&v));
        if !ok {
            return Err(FpError::config(
                "model.tabulate",
                format!("{n:?}"),
                format!(
                    "four node counts (theta_h, theta_k, omega_h, omega_k), each from 2 to \
                     {MAX_NODES_PER_AXIS}"
                ),
            ));
        }
        Ok([n[0], n[1], n[2], n[3]])
    }

    /// Tabulate `net` on `n` nodes per axis (`model.tabulate`, checked) over the box of
    /// `grid` (its angle windows and velocity walls), in parallel; refuses when the tables
    /// would not fit in the memory available.
    pub fn new(net: NeuralSdeModel, grid: &Grid, n: &[usize]) -> Result<Self> {
        let axes = [Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK];
        let hi = axes.map(|a| grid.hi(a));
        Self::on_box(net, grid.lo, hi, Self::check_nodes(n)?)
    }

    /// As [`new`](Self::new) on the box `[lo, hi]`.
    pub fn on_box(net: NeuralSdeModel, lo: [f64; 4], hi: [f64; 4], n: [usize; 4]) -> Result<Self> {
        Self::check_nodes(&n)?;
        if let Some(a) =
            (0..4).find(|&a| !(lo[a].is_finite() && hi[a].is_finite() && hi[a] > lo[a]))
        {
            return Err(FpError::config(
                "model.tabulate",
                format!("box [{}, {}] on axis {a}", lo[a], hi[a]),
                "a finite box with hi > lo on every axis",
            ));
        }
        let need = Self::bytes(n);
        // Where the machine's memory cannot be read, a fixed bound stands in for it.
        let avail = crate::grid::available_memory_bytes().unwrap_or(UNKNOWN_MEMORY_BYTES);
        if need > avail {
            return Err(FpError::config(
                "model.tabulate",
                format!("{n:?}"),
                format!("fewer nodes: the tables need {need} bytes and {avail} are available"),
            ));
        }
        // One more node beyond each end of every axis: the stage points of a step at a
        // velocity wall (`x + F h +- b sqrt(h)`) stay in the table.
        let h: [f64; 4] = std::array::from_fn(|a| (hi[a] - lo[a]) / (n[a] - 1) as f64);
        let lattice = Lattice::new(
            std::array::from_fn(|a| lo[a] - h[a]),
            std::array::from_fn(|a| hi[a] + h[a]),
            n.map(|v| v + 2),
        );
        let len = lattice.len();
        let mut corr = vec![[0.0; 2]; len];
        let mut diff = vec![[0.0; 4]; len];
        // Every step looks the tables up at scattered states: on huge pages, 22 MB at
        // 24^4 nodes are a dozen TLB entries instead of five thousand.
        crate::grid::advise_huge_inside(&corr);
        crate::grid::advise_huge_inside(&diff);
        corr.par_chunks_mut(BUILD_BATCH)
            .zip(diff.par_chunks_mut(BUILD_BATCH))
            .enumerate()
            .for_each(|(k, (c, d))| {
                let xs: Vec<[f64; 4]> = (0..c.len())
                    .map(|j| lattice.node(k * BUILD_BATCH + j))
                    .collect();
                net.correction_batch(&xs, c);
                let mut dd = vec![VelDiffusion::default(); xs.len()];
                net.diffusion_batch(&xs, &mut dd);
                for (o, v) in d.iter_mut().zip(&dd) {
                    *o = [v.d33, v.d34, v.d44, 0.0];
                }
            });
        let mut model = TabulatedNeuralSde {
            net,
            lattice,
            corr,
            diff,
            report: TabulationReport {
                nodes: n,
                lo,
                hi,
                samples: ERROR_SAMPLES,
                max_accel_error: 0.0,
                accel_scale: 0.0,
                max_diffusion_error: 0.0,
                diffusion_scale: 0.0,
            },
        };
        model.measure_error();
        Ok(model)
    }

    /// The points of the error measurement: the additive recurrence of the plastic
    /// number's 4D generalization (M. Roberts, "The unreasonable effectiveness of
    /// quasirandom sequences", 2018), `frac(1/2 + k alpha)`, `alpha_a = phi_4^-(a+1)`,
    /// `phi_4^5 = phi_4 + 1`, mapped onto the box.
    pub fn error_points(&self) -> Vec<[f64; 4]> {
        const PHI4: f64 = 1.167_303_978_261_418_7;
        let alpha: [f64; 4] = std::array::from_fn(|a| PHI4.powi(-(a as i32 + 1)));
        let (lo, hi) = (self.report.lo, self.report.hi);
        (0..ERROR_SAMPLES)
            .map(|k| {
                std::array::from_fn(|a| {
                    let u = (0.5 + k as f64 * alpha[a]).fract();
                    lo[a] + u * (hi[a] - lo[a])
                })
            })
            .collect()
    }

    fn measure_error(&mut self) {
        let xs = self.error_points();
        let mut c = vec![[0.0; 2]; xs.len()];
        self.net.correction_batch(&xs, &mut c);
        let mut d = vec![VelDiffusion::default(); xs.len()];
        self.net.diffusion_batch(&xs, &mut d);
        let mut r = self.report;
        for ((x, c), d) in xs.iter().zip(&c).zip(&d) {
            let inside = "the error points lie in the box, inside the lattice";
            let ct = self.table_correction(*x).expect(inside);
            let dt = self.table_diffusion(*x, &mut None).expect(inside);
            let (dt, de) = ([dt.d33, dt.d34, dt.d44], [d.d33, d.d34, d.d44]);
            for k in 0..2 {
                r.max_accel_error = r.max_accel_error.max((ct[k] - c[k]).abs());
                r.accel_scale = r.accel_scale.max(c[k].abs());
            }
            for k in 0..3 {
                r.max_diffusion_error = r.max_diffusion_error.max((dt[k] - de[k]).abs());
                r.diffusion_scale = r.diffusion_scale.max(de[k].abs());
            }
        }
        self.report = r;
    }

    /// The tabulation and its measured error.
    pub fn report(&self) -> TabulationReport {
        self.report
    }

    /// The interpolated correction `c~(x)`, or `None` outside the box.
    #[inline(always)]
    fn table_correction(&self, x: [f64; 4]) -> Option<[f64; 2]> {
        let (base, lo01, lo23) = self.lattice.locate_axes(x)?;
        Some(self.correction_in(base, &lo01, &lo23))
    }

    /// `c~` in the cell with lowest node `base` from the axis products of
    /// [`Lattice::locate_axes`]: two corners a register with AVX2
    /// ([`Lattice::interp2_pairs`]), else the 16 weights and [`Lattice::interp2`] (the
    /// same bits).
    #[inline(always)]
    fn correction_in(&self, base: usize, lo01: &[f64; 4], lo23: &[f64; 4]) -> [f64; 2] {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        {
            self.lattice.interp2_pairs(&self.corr, base, lo01, lo23)
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        {
            self.lattice
                .interp2(&self.corr, base, &corner_weights(lo01, lo23))
        }
    }

    /// The interpolated `D~(x)`, or `None` outside the box: summed over the angle corners
    /// first ([`Lattice::angle_sums`]), then over the velocity corners. `last` keeps the
    /// angle sums of the previous state of a batch: a state with the same angles (bit for
    /// bit) in the same cell uses them again (the same numbers, so the same bits), which
    /// spares three quarters of the corners for the Monte Carlo's support states, side by
    /// side with the same angles, and along a velocity plane.
    #[inline(always)]
    fn table_diffusion(&self, x: [f64; 4], last: &mut Option<AngleSums>) -> Option<VelDiffusion> {
        let (base, lo01, lo23) = self.lattice.locate_axes(x)?;
        Some(self.diffusion_in(x, base, &lo01, &lo23, last))
    }

    /// `D~` at `x` in the cell with lowest node `base` from the axis products of
    /// [`Lattice::locate_axes`] ([`table_diffusion`](Self::table_diffusion)).
    #[inline(always)]
    fn diffusion_in(
        &self,
        x: [f64; 4],
        base: usize,
        lo01: &[f64; 4],
        lo23: &[f64; 4],
        last: &mut Option<AngleSums>,
    ) -> VelDiffusion {
        let sums = self.angle_sums_at([x[0].to_bits(), x[1].to_bits()], base, lo01, last);
        let [d33, d34, d44, _] = sum4_lanes(|v| (lo23[v], &sums[v]));
        VelDiffusion { d33, d34, d44 }
    }

    /// The angle sums of `D~` in the cell with lowest node `base` at the angles whose bits
    /// are `key`: `last`'s when it holds that key and cell, otherwise formed
    /// ([`Lattice::angle_sums`]) and kept in `last`.
    #[inline(always)]
    fn angle_sums_at(
        &self,
        key: [u64; 2],
        base: usize,
        lo01: &[f64; 4],
        last: &mut Option<AngleSums>,
    ) -> [[f64; 4]; 4] {
        match last {
            Some((k, b, s)) if *k == key && *b == base => *s,
            _ => {
                let s = self.lattice.angle_sums(&self.diff, base, lo01);
                *last = Some((key, base, s));
                s
            }
        }
    }

    /// [`table_diffusion`](Self::table_diffusion) at four states at once, into `out`,
    /// when they share their angles (bit for bit), lie in the box and have their
    /// velocities in one cell (the Monte Carlo's four support states around one point);
    /// otherwise `false`, `out` untouched. The angle sums are formed once (or taken from
    /// `last`); the velocity weights and the velocity sum run with one state per lane:
    /// per lane the same IEEE operations on the same operands, in the same order, as
    /// [`Lattice::locate_axes`] (both through [`cell_lanes`]) and [`sum4_lanes`] on that
    /// state, so the same bits, without a locate, a velocity sum and a store per state.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn table_diffusion4(
        &self,
        xs: &[[f64; 4]; 4],
        out: &mut [VelDiffusion; 4],
        last: &mut Option<AngleSums>,
    ) -> bool {
        use std::arch::x86_64::*;
        let key = [xs[0][0].to_bits(), xs[0][1].to_bits()];
        if xs[1..]
            .iter()
            .any(|x| [x[0].to_bits(), x[1].to_bits()] != key)
        {
            return false;
        }
        let Some((base, lo01, _)) = self.lattice.locate_axes(xs[0]) else {
            return false;
        };
        let l = &self.lattice;
        // SAFETY: AVX2 is compiled in (the `cfg` above); `xs` is `[[f64; 4]; 4]`, sixteen
        // consecutive doubles ([`crate::lanes::load4x4`]), and `out` `[VelDiffusion; 4]`,
        // four `repr(C)` records of three doubles ([`crate::lanes::store3x4`]).
        unsafe {
            // The two velocities of the four states, one state per lane.
            let [_, _, v2, v3] = crate::lanes::load4x4(xs.as_ptr() as *const f64);
            let v = [v2, v3];
            // The locate along the two velocity axes, one state a lane.
            let mut ok = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
            let mut om = [_mm256_setzero_pd(); 2];
            let mut w = [_mm256_setzero_pd(); 2];
            for k in 0..2 {
                let a = 2 + k;
                let c = cell_lanes(
                    v[k],
                    _mm256_set1_pd(l.lo[a]),
                    _mm256_set1_pd(l.inv[a]),
                    _mm256_set1_pd(l.top[a]),
                    _mm256_set1_pd(l.last_cell[a]),
                );
                // In the box, and in the first state's cell (the one `base` is of).
                let same = _mm256_cmp_pd::<_CMP_EQ_OQ>(c.cell, _mm256_permute4x64_pd::<0>(c.cell));
                ok = _mm256_and_pd(ok, _mm256_and_pd(same, c.inside));
                (w[k], om[k]) = (c.w, c.om);
            }
            if _mm256_movemask_pd(ok) != 0b1111 {
                return false;
            }
            // `lo23` of each state: `(om2 om3, w2 om3, om2 w3, w2 w3)`.
            let lo23 = [
                _mm256_mul_pd(om[0], om[1]),
                _mm256_mul_pd(w[0], om[1]),
                _mm256_mul_pd(om[0], w[1]),
                _mm256_mul_pd(w[0], w[1]),
            ];
            let sums = self.angle_sums_at(key, base, &lo01, last);
            // Entry `e` of each state: `(lo23_0 S_0e + lo23_1 S_1e) + (lo23_2 S_2e + lo23_3 S_3e)`.
            let entry = |e: usize| {
                let t = |c: usize| _mm256_mul_pd(lo23[c], _mm256_set1_pd(sums[c][e]));
                _mm256_add_pd(_mm256_add_pd(t(0), t(1)), _mm256_add_pd(t(2), t(3)))
            };
            crate::lanes::store3x4(out.as_mut_ptr() as *mut f64, [entry(0), entry(1), entry(2)]);
        }
        true
    }
}

/// The angle sums of `D~` at one state ([`Lattice::angle_sums`]), with the bits of its
/// angles and its cell's lowest node: what a batch keeps for the next state.
type AngleSums = ([u64; 2], usize, [[f64; 4]; 4]);

/// Fill `out[p]` from the table where `x` is in the box, and hand the other states to
/// the exact batched evaluation `exact` ([`fill_outside`]), so the batch gives bitwise
/// what the pointwise methods give.
fn batch_with_fallback<T: Copy + Default>(
    xs: &[[f64; 4]],
    out: &mut [T],
    mut table: impl FnMut([f64; 4]) -> Option<T>,
    exact: impl FnOnce(&[[f64; 4]], &mut [T]),
) {
    let mut outside = Vec::new();
    for (p, (o, x)) in out.iter_mut().zip(xs).enumerate() {
        match table(*x) {
            Some(v) => *o = v,
            None => outside.push(p),
        }
    }
    fill_outside(xs, out, &outside, exact);
}

/// `out[p]` for the states `p` of `outside` by the exact batched evaluation `exact`
/// (gathered, then scattered back).
fn fill_outside<T: Copy + Default>(
    xs: &[[f64; 4]],
    out: &mut [T],
    outside: &[usize],
    exact: impl FnOnce(&[[f64; 4]], &mut [T]),
) {
    if outside.is_empty() {
        return;
    }
    let sub: Vec<[f64; 4]> = outside.iter().map(|&p| xs[p]).collect();
    let mut vals = vec![T::default(); sub.len()];
    exact(&sub, &mut vals);
    for (&p, v) in outside.iter().zip(vals) {
        out[p] = v;
    }
}

impl Model for TabulatedNeuralSde {
    fn name(&self) -> &str {
        "mlp"
    }

    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        let a = self.net.prior.accel(x);
        let c = self
            .table_correction(x)
            .unwrap_or_else(|| self.net.correction(x));
        [a[0] + c[0], a[1] + c[1]]
    }

    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
        self.table_diffusion(x, &mut None)
            .unwrap_or_else(|| self.net.diffusion(x))
    }

    fn accel_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        batch_with_fallback(
            xs,
            out,
            |x| self.table_correction(x),
            |s, o| self.net.correction_batch(s, o),
        );
        self.net.add_prior_batch(xs, out);
    }

    /// Four states at a time where they share their angles and velocity cell
    /// (`table_diffusion4`, with AVX2), the others one by one: the same values either way.
    fn diffusion_batch(&self, xs: &[[f64; 4]], out: &mut [VelDiffusion]) {
        let mut last = None;
        let mut outside = Vec::new();
        for (c, (xc, oc)) in xs.chunks(4).zip(out.chunks_mut(4)).enumerate() {
            #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
            if let (Ok(x4), Ok(o4)) = (xc.try_into(), (&mut *oc).try_into()) {
                if self.table_diffusion4(x4, o4, &mut last) {
                    continue;
                }
            }
            for (k, (x, o)) in xc.iter().zip(oc.iter_mut()).enumerate() {
                match self.table_diffusion(*x, &mut last) {
                    Some(v) => *o = v,
                    None => outside.push(4 * c + k),
                }
            }
        }
        fill_outside(xs, out, &outside, |s, o| self.net.diffusion_batch(s, o));
    }

    /// One locate per state for both tables (the Monte Carlo asks for both at a path's
    /// state); the same values as the two calls.
    fn accel_diffusion_batch(&self, xs: &[[f64; 4]], a: &mut [[f64; 2]], d: &mut [VelDiffusion]) {
        let mut last = None;
        let mut outside = Vec::new();
        for (p, ((x, a), d)) in xs.iter().zip(a.iter_mut()).zip(d.iter_mut()).enumerate() {
            match self.lattice.locate_axes(*x) {
                Some((base, lo01, lo23)) => {
                    *a = self.correction_in(base, &lo01, &lo23);
                    *d = self.diffusion_in(*x, base, &lo01, &lo23, &mut last);
                }
                None => outside.push(p),
            }
        }
        fill_outside(xs, a, &outside, |s, o| self.net.correction_batch(s, o));
        fill_outside(xs, d, &outside, |s, o| self.net.diffusion_batch(s, o));
        self.net.add_prior_batch(xs, a);
    }

    fn tabulation(&self) -> Option<TabulationReport> {
        Some(self.report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::mlp::Mlp;
    use crate::model::two_link::{Preset, TwoLinkModel};

    /// The swing example's box.
    const LO: [f64; 4] = [-0.5, -0.3, -1.5, -6.5];
    const HI: [f64; 4] = [0.8, 1.5, 5.5, 8.0];

    /// A 5-16-16-2 / 5-8-3 Neural SDE on the adult two-link prior, inputs standardized as
    /// the trainer would for swing data.
    fn net() -> NeuralSdeModel {
        NeuralSdeModel {
            prior: TwoLinkModel::preset(Preset::Adult, 75.0, 1.75),
            valve: 0.5,
            mean: [0.1, 0.6, 2.0, 1.0, 0.5],
            std: [0.2, 0.4, 2.0, 4.0, 0.3],
            drift: Mlp::pseudo_random(&[5, 16, 16, 2], 1, 0.6),
            diffusion: Mlp::pseudo_random(&[5, 8, 3], 2, 0.6),
            drift_scale: [5.0, 10.0],
            diffusion_scale: 0.5,
            diffusion_gain: [1.0, 1.0],
            gate_radius: 3.0,
        }
    }

    fn table(n: usize) -> TabulatedNeuralSde {
        TabulatedNeuralSde::on_box(net(), LO, HI, [n; 4]).unwrap()
    }

    fn bits(d: VelDiffusion) -> [u64; 3] {
        [d.d33, d.d34, d.d44].map(f64::to_bits)
    }

    /// At the nodes the table is the network, to the rounding of the node's position in
    /// its cell (measured: 6.1e-16 relative at most).
    #[test]
    fn the_table_is_the_network_at_the_nodes() {
        let t = TabulatedNeuralSde::on_box(net(), LO, HI, [5, 6, 7, 8]).unwrap();
        let exact = net();
        let mut worst = 0.0f64;
        for k in [0, 1, 17, 333, 1000, 1679] {
            let x = t.lattice.node(k);
            let (a, ae) = (t.accel(x), exact.accel(x));
            let (d, de) = (t.diffusion(x), exact.diffusion(x));
            for i in 0..2 {
                worst = worst.max((a[i] - ae[i]).abs() / ae[i].abs().max(1.0));
            }
            for (u, v) in [(d.d33, de.d33), (d.d34, de.d34), (d.d44, de.d44)] {
                worst = worst.max((u - v).abs() / v.abs().max(1e-3));
            }
        }
        assert!(worst < 4e-15, "{worst:e}");
    }

    /// Multilinear interpolation is second order: doubling the nodes per axis divides
    /// the largest error at the sample points by about 4. Measured on 9, 17 and 33 nodes:
    /// 3.28 then 3.76 for the drift correction, 3.53 then 4.10 for `D` (the coarsest
    /// lattice is not yet in the asymptotic range); 33 nodes leave 0.4 % of the
    /// correction's scale and 0.11 % of `D`'s.
    #[test]
    fn the_error_falls_as_the_square_of_the_spacing() {
        let r: Vec<TabulationReport> = [9, 17, 33].map(|n| table(n).report()).to_vec();
        let ratio = |i: usize| {
            (
                r[i].max_accel_error / r[i + 1].max_accel_error,
                r[i].max_diffusion_error / r[i + 1].max_diffusion_error,
            )
        };
        let (a0, d0) = ratio(0);
        let (a1, d1) = ratio(1);
        eprintln!(
            "error ratios: drift {a0:.2}, {a1:.2}; D {d0:.2}, {d1:.2}; finest {:?}",
            r[2]
        );
        assert!(
            (3.0..4.5).contains(&a0) && (3.0..4.5).contains(&d0),
            "{a0} {d0}: {r:?}"
        );
        assert!(
            (3.5..4.5).contains(&a1) && (3.5..4.5).contains(&d1),
            "{a1} {d1}: {r:?}"
        );
        assert!(r[2].max_accel_error < 6e-3 * r[2].accel_scale, "{:?}", r[2]);
        assert!(
            r[2].max_diffusion_error < 2e-3 * r[2].diffusion_scale,
            "{:?}",
            r[2]
        );
    }

    /// The batched calls give bitwise the pointwise values, in the box and outside it,
    /// and outside the box the model is the network itself, bitwise.
    #[test]
    fn batches_are_pointwise_and_the_network_is_exact_outside_the_box() {
        let t = table(6);
        let exact = net();
        let xs = [
            [0.1, 0.5, 1.0, 2.0],
            [-0.9, 0.5, 1.0, 2.0], // below the hip window and its margin node
            [0.7, 1.4, 5.4, 7.9],
            [0.1, 0.5, 1.0, 11.0], // above the knee-velocity wall and its margin node
            [0.1, 0.5, 1.0, 8.5],  // above the wall, in the margin: tabulated
            [f64::NAN, 0.5, 1.0, 2.0],
            [-0.5, -0.3, -1.5, -6.5], // the lowest corner
            // Side by side with the same angles: the same cell (angle sums used again),
            // another velocity cell, the same cell again, other angles in that cell.
            [0.3, 0.9, 2.0, 1.0],
            [0.3, 0.9, 2.01, 1.02],
            [0.3, 0.9, 4.9, -5.0],
            [0.3, 0.9, 2.02, 0.99],
            [0.3001, 0.9, 2.02, 0.99],
        ];
        let mut a = [[0.0; 2]; 12];
        let mut d = [VelDiffusion::default(); 12];
        t.accel_batch(&xs, &mut a);
        t.diffusion_batch(&xs, &mut d);
        for (i, x) in xs.iter().enumerate() {
            assert_eq!(
                a[i].map(f64::to_bits),
                t.accel(*x).map(f64::to_bits),
                "{x:?}"
            );
            assert_eq!(bits(d[i]), bits(t.diffusion(*x)), "{x:?}");
        }
        for x in [xs[1], xs[3]] {
            assert_eq!(
                t.accel(x).map(f64::to_bits),
                exact.accel(x).map(f64::to_bits)
            );
            assert_eq!(bits(t.diffusion(x)), bits(exact.diffusion(x)));
        }
        // Inside, the table differs from the network (it is an approximation).
        assert_ne!(t.accel(xs[0]), exact.accel(xs[0]));
        assert_ne!(t.accel(xs[4]), exact.accel(xs[4]));
    }

    /// Four states side by side with the same angles take the four-lane path when their
    /// velocities share a cell, and give bitwise the one-by-one values either way: in one
    /// cell, straddling a velocity node, with one state beyond the box (the network's
    /// value), with a NaN velocity, with angles that differ in the last bit, and a batch
    /// whose length is not a multiple of four.
    #[test]
    fn four_states_side_by_side_are_the_pointwise_ones_bitwise() {
        let t = table(6);
        let x = [0.3, 0.9, 2.0, 1.0];
        let with = |dv: [[f64; 2]; 4]| dv.map(|[a, b]| [x[0], x[1], x[2] + a, x[3] + b]);
        // The velocity node between cells nearest above `x`'s omega_h.
        let l = &t.lattice;
        let node = l.lo[2] + ((x[2] - l.lo[2]) * l.inv[2]).ceil() / l.inv[2];
        let groups: Vec<([[f64; 4]; 4], bool)> = vec![
            (
                with([[0.01, 0.02], [-0.01, -0.02], [0.0, 0.015], [0.0, -0.015]]),
                true,
            ),
            (
                with([
                    [0.0, 0.0],
                    [node - x[2] + 1e-9, 0.0],
                    [0.01, 0.0],
                    [-0.01, 0.0],
                ]),
                false,
            ),
            (
                with([[0.0, 0.0], [0.0, 20.0], [0.01, 0.0], [-0.01, 0.0]]),
                false,
            ),
            (
                with([[0.0, 0.0], [f64::NAN, 0.0], [0.01, 0.0], [-0.01, 0.0]]),
                false,
            ),
            (
                {
                    let mut g = with([[0.01, 0.0], [-0.01, 0.0], [0.0, 0.01], [0.0, -0.01]]);
                    g[3][1] = f64::from_bits(g[3][1].to_bits() + 1);
                    g
                },
                false,
            ),
        ];
        let mut xs: Vec<[f64; 4]> = groups.iter().flat_map(|(g, _)| *g).collect();
        xs.extend(&groups[0].0[..3]);
        let mut d = vec![VelDiffusion::default(); xs.len()];
        t.diffusion_batch(&xs, &mut d);
        for (x, d) in xs.iter().zip(&d) {
            assert_eq!(bits(*d), bits(t.diffusion(*x)), "{x:?}");
        }
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        for (g, four) in &groups {
            let mut out = [VelDiffusion::default(); 4];
            assert_eq!(t.table_diffusion4(g, &mut out, &mut None), *four, "{g:?}");
        }
    }

    /// One call for the drift and `D` at the same states gives bitwise the two calls, in
    /// the box and outside it.
    #[test]
    fn the_joint_batch_is_the_two_batches_bitwise() {
        let t = table(6);
        let mut xs = t.error_points()[..40].to_vec();
        xs.extend([
            [-0.9, 0.5, 1.0, 2.0],
            [0.1, 0.5, 1.0, 11.0],
            [f64::NAN, 0.5, 1.0, 2.0],
        ]);
        let n = xs.len();
        let (mut a, mut d) = (vec![[0.0; 2]; n], vec![VelDiffusion::default(); n]);
        let (mut a2, mut d2) = (a.clone(), d.clone());
        t.accel_diffusion_batch(&xs, &mut a, &mut d);
        t.accel_batch(&xs, &mut a2);
        t.diffusion_batch(&xs, &mut d2);
        for i in 0..n {
            assert_eq!(
                a[i].map(f64::to_bits),
                a2[i].map(f64::to_bits),
                "{:?}",
                xs[i]
            );
            assert_eq!(bits(d[i]), bits(d2[i]), "{:?}", xs[i]);
        }
    }

    /// The vector paths sum the same products in the same tree as the portable loop.
    #[test]
    fn the_vector_interpolation_is_the_portable_one_bitwise() {
        let t = table(5);
        let mut nonzero = 0;
        for x in t.error_points().iter().take(500) {
            let (base, w) = t.lattice.locate(*x).unwrap();
            let (c, c2) = (
                t.lattice.interp(&t.corr, base, &w),
                t.lattice.interp2(&t.corr, base, &w),
            );
            assert_eq!(c.map(f64::to_bits), c2.map(f64::to_bits));
            let (base, lo01, lo23) = t.lattice.locate_axes(*x).unwrap();
            #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
            {
                let c4 = t.lattice.interp2_pairs(&t.corr, base, &lo01, &lo23);
                assert_eq!(c.map(f64::to_bits), c4.map(f64::to_bits));
            }
            nonzero += (c[0] != 0.0 && c[1] != 0.0) as usize;
            let sums = t.lattice.angle_sums(&t.diff, base, &lo01);
            let cell = &t.diff[base..];
            for v in 0..4 {
                let portable = sum4_portable(|a| (lo01[a], &cell[t.lattice.corners[a + 4 * v]]));
                assert_eq!(sums[v].map(f64::to_bits), portable.map(f64::to_bits));
            }
            let (d, d4) = (
                sum4_portable(|v| (lo23[v], &sums[v])),
                sum4_lanes(|v| (lo23[v], &sums[v])),
            );
            assert_eq!(d.map(f64::to_bits), d4.map(f64::to_bits));
            // The angle-first sum is the multilinear interpolant to rounding, relative to
            // the sum of the products' magnitudes (measured: 4.2e-16 at most).
            let full = t.lattice.interp(&t.diff, base, &w);
            for k in 0..3 {
                let scale: f64 = (0..16)
                    .map(|c| w[c] * cell[t.lattice.corners[c]][k].abs())
                    .sum();
                assert!((d[k] - full[k]).abs() <= 1e-15 * scale, "{x:?}");
            }
        }
        // The drift correction compared is not zero (measured: at all 500 points).
        assert_eq!(nonzero, 500);
    }

    /// The vector `locate` finds the portable one's cell and weights bitwise, and the
    /// same states outside: the box's walls, the lattice's outer nodes, just inside and
    /// just beyond them, NaN.
    #[test]
    fn the_vector_locate_is_the_portable_one_bitwise() {
        let t = TabulatedNeuralSde::on_box(net(), LO, HI, [5, 6, 7, 9]).unwrap();
        let (llo, lhi) = (t.lattice.lo, t.lattice.hi);
        let mut xs = t.error_points();
        xs.extend([LO, HI, llo, lhi, [0.0, 0.0, 0.0, f64::NAN]]);
        // Just inside and just beyond the outer nodes of each axis.
        for a in 0..4 {
            for (edge, step) in [
                (llo[a], 1e-12),
                (lhi[a], -1e-12),
                (llo[a], -1e-12),
                (lhi[a], 1e-12),
            ] {
                let mut x = [0.1, 0.5, 1.0, 2.0];
                x[a] = edge + step;
                xs.push(x);
            }
        }
        xs.extend((0..9).map(|k| t.lattice.node(k * 211)));
        let mut outside = 0;
        for x in xs {
            let (a, b) = (t.lattice.locate_axes(x), t.lattice.locate_axes_portable(x));
            assert_eq!(a.is_some(), b.is_some(), "{x:?}");
            outside += usize::from(a.is_none());
            if let (Some((ba, a01, a23)), Some((bb, b01, b23))) = (a, b) {
                assert_eq!(ba, bb, "{x:?}");
                assert_eq!(a01.map(f64::to_bits), b01.map(f64::to_bits), "{x:?}");
                assert_eq!(a23.map(f64::to_bits), b23.map(f64::to_bits), "{x:?}");
            }
        }
        // The NaN and the eight points beyond the outer nodes.
        assert_eq!(outside, 9);
    }

    /// The parallel build gives bitwise the same tables on 1 and on 3 threads.
    #[test]
    fn the_build_is_the_same_on_any_number_of_threads() {
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| TabulatedNeuralSde::on_box(net(), LO, HI, [7, 6, 5, 9]).unwrap())
        };
        let (a, b) = (on(1), on(3));
        let bits = |t: &TabulatedNeuralSde| {
            let c: Vec<u64> = t.corr.iter().flatten().map(|v| v.to_bits()).collect();
            let d: Vec<u64> = t.diff.iter().flatten().map(|v| v.to_bits()).collect();
            (c, d)
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.report(), b.report());
    }

    /// `D~` is a convex combination of the nodes' `D`: positive semi-definite.
    #[test]
    fn the_interpolated_diffusion_is_positive_semidefinite() {
        let t = table(4);
        for x in t.error_points() {
            let d = t.diffusion(x);
            assert!(d.d33 >= 0.0 && d.d44 >= 0.0, "{d:?}");
            assert!(d.d34 * d.d34 <= d.d33 * d.d44 * (1.0 + 1e-12), "{d:?}");
        }
    }

    #[test]
    fn bad_node_counts_are_refused_by_name() {
        for n in [vec![4, 4, 4], vec![4, 1, 4, 4], vec![4, 4, 4, 2000]] {
            let e = TabulatedNeuralSde::check_nodes(&n).unwrap_err().to_string();
            assert!(
                e.contains("model.tabulate") && e.contains("from 2 to 1024"),
                "{e}"
            );
        }
        // 1026^4 nodes of 48 bytes: far more than any machine here; refused, not allocated.
        let e = TabulatedNeuralSde::on_box(net(), LO, HI, [1024; 4])
            .unwrap_err()
            .to_string();
        assert!(e.contains("fewer nodes") && e.contains("bytes"), "{e}");
        let e = TabulatedNeuralSde::on_box(net(), LO, [0.8, -0.3, 5.5, 8.0], [4; 4])
            .unwrap_err()
            .to_string();
        assert!(e.contains("hi > lo"), "{e}");
    }
}
