//! Blocked storage of the density inside the solver.
//!
//! Users see C-order `(theta_h, theta_k, omega_h, omega_k)` arrays; the solver keeps the
//! density in 4D tiles of at most `4 x 4 x 4 x 8` cells ([`BLOCK`]), tiles in lexicographic order
//! of their block indices, cells C-ordered inside a tile. Both passes of a step then
//! read and write whole tiles, which are contiguous (4 KiB): the angle pass
//! takes all tiles of one velocity block, the velocity pass all tiles of one angle block.
//! In C order one of the two passes would have to jump by a whole velocity plane per
//! 64-byte run, which no hardware prefetcher follows.
//!
//! Axes need not be multiples of the block extents: the last block of an axis is shorter. With block
//! starts `s_a(I) = I B` and extents `e_a(I)`, the tile `(I, J, K, L)` starts at
//!
//! ```text
//! s0(I) n1 n2 n3 + e0(I) [ s1(J) n2 n3 + e1(J) ( s2(K) n3 + e2(K) s3(L) ) ]
//! ```
//!
//! (all tiles of block row `I` form one slab, and so on inward).

use rayon::prelude::*;

/// Largest block extent per axis `(theta_h, theta_k, omega_h, omega_k)`: angle-pass
/// tasks hold `n_theta_h n_theta_k 4 x 8` cells, velocity-pass tasks `4 x 4` planes,
/// and velocity-plane rows are copied in runs of 8 (one cache line).
pub const BLOCK: [usize; 4] = [4, 4, 4, 8];

/// The blocking of a grid's `n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blocking {
    pub n: [usize; 4],
    pub b: [usize; 4],
}

impl Blocking {
    pub fn new(n: [usize; 4]) -> Self {
        Blocking {
            n,
            b: [0, 1, 2, 3].map(|a| n[a].clamp(1, BLOCK[a])),
        }
    }

    /// The blocking under which the blocked order *is* C order (tiles are whole
    /// velocity planes), so C-order arrays can use the same plane-wise routines.
    pub fn c_order(n: [usize; 4]) -> Self {
        Blocking {
            n,
            b: [1, 1, n[2].max(1), n[3].max(1)],
        }
    }

    /// Number of blocks along axis `a`.
    #[inline]
    pub fn n_blocks(&self, a: usize) -> usize {
        self.n[a].div_ceil(self.b[a])
    }

    /// Extent of block `i` along axis `a`.
    #[inline]
    pub fn ext(&self, a: usize, i: usize) -> usize {
        self.b[a].min(self.n[a] - i * self.b[a])
    }

    /// Offset of tile `t` (block indices) in the blocked buffer.
    #[inline]
    pub fn tile_offset(&self, t: [usize; 4]) -> usize {
        let n = self.n;
        let s = |a: usize| t[a] * self.b[a];
        let e = |a: usize| self.ext(a, t[a]);
        s(0) * n[1] * n[2] * n[3] + e(0) * (s(1) * n[2] * n[3] + e(1) * (s(2) * n[3] + e(2) * s(3)))
    }

    /// Extents of tile `t`.
    #[inline]
    pub fn tile_ext(&self, t: [usize; 4]) -> [usize; 4] {
        [
            self.ext(0, t[0]),
            self.ext(1, t[1]),
            self.ext(2, t[2]),
            self.ext(3, t[3]),
        ]
    }

    /// Blocked index of cell `i`.
    #[inline]
    pub fn index(&self, i: [usize; 4]) -> usize {
        let t = [
            i[0] / self.b[0],
            i[1] / self.b[1],
            i[2] / self.b[2],
            i[3] / self.b[3],
        ];
        let e = self.tile_ext(t);
        let r = [
            i[0] % self.b[0],
            i[1] % self.b[1],
            i[2] % self.b[2],
            i[3] % self.b[3],
        ];
        self.tile_offset(t) + ((r[0] * e[1] + r[1]) * e[2] + r[2]) * e[3] + r[3]
    }

    /// Copy a C-order array into blocked order (`out` must have the same length).
    pub fn to_blocked(&self, c: &[f64], out: &mut [f64]) {
        assert_eq!(c.len(), out.len());
        let [_, n1, n2, n3] = self.n;
        // Parallel over angle-plane rows (i0, i1): each writes disjoint cells.
        let ptr = SyncPtr(out.as_mut_ptr());
        c.par_chunks(n2 * n3).enumerate().for_each(|(ab, plane)| {
            let (i0, i1) = (ab / n1, ab % n1);
            self.for_each_run(i0, i1, |i2, i3, at, len| {
                let src = &plane[i2 * n3 + i3..][..len];
                // SAFETY: `index` is a bijection onto 0..len and a run stays inside one
                // tile row, so each cell is written once.
                unsafe { std::ptr::copy_nonoverlapping(src.as_ptr(), ptr.get().add(at), len) };
            });
        });
    }

    /// Copy a blocked array back into C order.
    pub fn to_c_order(&self, blocked: &[f64], out: &mut [f64]) {
        assert_eq!(blocked.len(), out.len());
        let [_, n1, n2, n3] = self.n;
        out.par_chunks_mut(n2 * n3)
            .enumerate()
            .for_each(|(ab, plane)| {
                let (i0, i1) = (ab / n1, ab % n1);
                self.for_each_run(i0, i1, |i2, i3, at, len| {
                    plane[i2 * n3 + i3..][..len].copy_from_slice(&blocked[at..at + len]);
                });
            });
    }

    /// The velocity plane `(i0, i1)` as runs that are contiguous in both orders: for each
    /// `omega_h` row `i2` and each tile along `omega_k`, `f(i2, i3, at, len)` with `i3`
    /// the run's first `omega_k` index, `at` its blocked index and `len` its length (the
    /// tile's extent).
    fn for_each_run(&self, i0: usize, i1: usize, mut f: impl FnMut(usize, usize, usize, usize)) {
        for i2 in 0..self.n[2] {
            for t3 in 0..self.n_blocks(3) {
                let i3 = t3 * self.b[3];
                f(i2, i3, self.index([i0, i1, i2, i3]), self.ext(3, t3));
            }
        }
    }
}

/// `dst = src`, with a length of `N` as a fixed-size copy the compiler keeps inline
/// (vector moves). A plain loop, or `copy_from_slice`, becomes a call to `memcpy`, which
/// costs more than the copy for runs this short (the velocity pass copies its planes in
/// runs of one cache line, [`BLOCK`]`[3]` values). Other lengths go out of line, so that
/// the compiler cannot merge both paths back into one `memcpy` call.
#[inline(always)]
pub(crate) fn copy_short<const N: usize>(dst: &mut [f64], src: &[f64]) {
    if let (Ok(d), Ok(s)) = (
        <&mut [f64; N]>::try_from(&mut *dst),
        <&[f64; N]>::try_from(src),
    ) {
        *d = *s;
    } else {
        copy_any(dst, src);
    }
}

/// The out-of-line path of [`copy_short`].
#[inline(never)]
fn copy_any(dst: &mut [f64], src: &[f64]) {
    dst.copy_from_slice(src);
}

/// Copy the velocity planes of angle block `(I, J)` out of the blocked buffer into
/// `planes` (`e0 * e1` planes of `nwh x nwk`, C order), or back when `back` is set.
///
/// # Safety
/// `p` must point to the blocked density of `blk`, and no other task may touch the tiles
/// of angle block `(ib, jb)` meanwhile.
pub(crate) unsafe fn copy_angle_block(
    blk: &Blocking,
    p: *mut f64,
    ib: usize,
    jb: usize,
    planes: &mut [f64],
    back: bool,
) {
    let [_, _, nwh, nwk] = blk.n;
    let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
    let pl = nwh * nwk;
    for kb in 0..blk.n_blocks(2) {
        for lb in 0..blk.n_blocks(3) {
            let t = [ib, jb, kb, lb];
            let [_, _, e2, e3] = blk.tile_ext(t);
            let off = blk.tile_offset(t);
            let tile = std::slice::from_raw_parts_mut(p.add(off), e0 * e1 * e2 * e3);
            for r01 in 0..e0 * e1 {
                for r2 in 0..e2 {
                    let src = (r01 * e2 + r2) * e3;
                    let dst = r01 * pl + (kb * blk.b[2] + r2) * nwk + lb * blk.b[3];
                    let (t, q) = (&mut tile[src..src + e3], &mut planes[dst..dst + e3]);
                    if back {
                        copy_short::<{ BLOCK[3] }>(t, q);
                    } else {
                        copy_short::<{ BLOCK[3] }>(q, t);
                    }
                }
            }
        }
    }
}

/// Copy the tiles of velocity block `(kb, lb)` into `tile` as `theta_h x theta_k x lanes`
/// (lanes = the block's `(omega_h, omega_k)` cells, C order), multiplied by `scale`; with
/// `back`, copy `tile` into the tiles instead (no scaling).
///
/// # Safety
/// `p` must point to the blocked density of `blk`, and no other task may touch the tiles
/// of velocity block `(kb, lb)` meanwhile.
pub(crate) unsafe fn copy_velocity_block(
    blk: &Blocking,
    p: *mut f64,
    kb: usize,
    lb: usize,
    tile: &mut [f64],
    scale: f64,
    back: bool,
) {
    let nk = blk.n[1];
    let nl = blk.ext(2, kb) * blk.ext(3, lb);
    for ib in 0..blk.n_blocks(0) {
        for jb in 0..blk.n_blocks(1) {
            let t = [ib, jb, kb, lb];
            let [e0, e1, _, _] = blk.tile_ext(t);
            let off = blk.tile_offset(t);
            let cells = std::slice::from_raw_parts_mut(p.add(off), e0 * e1 * nl);
            for r0 in 0..e0 {
                for r1 in 0..e1 {
                    let i = ((ib * blk.b[0] + r0) * nk + jb * blk.b[1] + r1) * nl;
                    let run = &mut cells[(r0 * e1 + r1) * nl..(r0 * e1 + r1 + 1) * nl];
                    if back {
                        copy_short::<{ BLOCK[2] * BLOCK[3] }>(run, &tile[i..i + nl]);
                    } else {
                        for (d, &v) in tile[i..i + nl].iter_mut().zip(run.iter()) {
                            *d = v * scale;
                        }
                    }
                }
            }
        }
    }
}

/// A raw pointer that tasks writing disjoint cells may share.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr(pub(crate) *mut f64);
// SAFETY: users hand each task a disjoint set of indices (documented at each use).
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer. A method (not the field) so that a closure captures the whole
    /// `SyncPtr`, which is `Send`, rather than the bare pointer field.
    #[inline(always)]
    pub(crate) fn get(self) -> *mut f64 {
        self.0
    }
}

/// `dst (cols x rows) = src (rows x cols)^T`, both row-major.
///
/// In 4 x 4 register blocks, the ragged edges element by element. On x86-64 with AVX
/// (part of the build's x86-64-v3 baseline) a block is four row loads, eight shuffles
/// and four column stores ([`transpose_4x4_avx`]); left to itself the compiler moved the
/// block one value at a time (16 scalar loads and stores, about 2.7 cycles per value on
/// a velocity plane). Elsewhere the portable [`transpose_4x4`]. A pure copy: the result
/// does not depend on which runs.
pub(crate) fn transpose(src: &[f64], dst: &mut [f64], rows: usize, cols: usize) {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    // SAFETY: `transpose_with` hands the block only `(i0, j0)` with `i0 + 4 <= rows`,
    // `j0 + 4 <= cols`, after asserting both slices hold `rows * cols` values; AVX is
    // enabled at compile time (this statement's `cfg`).
    transpose_with(src, dst, rows, cols, |s, d, i0, j0| unsafe {
        transpose_4x4_avx(s, d, rows, cols, i0, j0)
    });
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
    transpose_with(src, dst, rows, cols, |s, d, i0, j0| {
        transpose_4x4(s, d, rows, cols, i0, j0)
    });
}

/// [`transpose`] with the 4 x 4 block at `(i0, j0)` moved by `block`, which is called
/// only with `i0 + 4 <= rows` and `j0 + 4 <= cols`, after both lengths are checked.
#[inline(always)]
fn transpose_with(
    src: &[f64],
    dst: &mut [f64],
    rows: usize,
    cols: usize,
    mut block: impl FnMut(&[f64], &mut [f64], usize, usize),
) {
    assert!(src.len() >= rows * cols && dst.len() >= rows * cols);
    let (r4, c4) = (rows / 4 * 4, cols / 4 * 4);
    for i0 in (0..r4).step_by(4) {
        for j0 in (0..c4).step_by(4) {
            block(src, dst, i0, j0);
        }
    }
    transpose_edges(src, dst, rows, cols);
}

/// The 4 x 4 block at `(i0, j0)` of [`transpose`]: four row loads, the register
/// transpose [`crate::lanes::transpose4`], four column stores.
///
/// # Safety
/// `(i0 + 4) <= rows`, `(j0 + 4) <= cols`, both slices at least `rows * cols` long, and
/// the CPU has AVX.
#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
#[inline(always)]
unsafe fn transpose_4x4_avx(
    src: &[f64],
    dst: &mut [f64],
    rows: usize,
    cols: usize,
    i0: usize,
    j0: usize,
) {
    use std::arch::x86_64::{_mm256_loadu_pd, _mm256_storeu_pd};
    let s = src.as_ptr().add(i0 * cols + j0);
    let rows4 = [0, 1, 2, 3].map(|k| _mm256_loadu_pd(s.add(k * cols)));
    let d = dst.as_mut_ptr().add(j0 * rows + i0);
    for (k, c) in crate::lanes::transpose4(rows4).into_iter().enumerate() {
        _mm256_storeu_pd(d.add(k * rows), c);
    }
}

/// The portable 4 x 4 block of [`transpose`], through a local array.
#[cfg_attr(all(target_arch = "x86_64", target_feature = "avx"), allow(dead_code))]
#[inline(always)]
fn transpose_4x4(src: &[f64], dst: &mut [f64], rows: usize, cols: usize, i0: usize, j0: usize) {
    let mut b = [[0.0f64; 4]; 4];
    for (k, row) in b.iter_mut().enumerate() {
        row.copy_from_slice(&src[(i0 + k) * cols + j0..(i0 + k) * cols + j0 + 4]);
    }
    for j in 0..4 {
        let out = &mut dst[(j0 + j) * rows + i0..(j0 + j) * rows + i0 + 4];
        out.copy_from_slice(&[b[0][j], b[1][j], b[2][j], b[3][j]]);
    }
}

/// The cells of [`transpose`] outside its 4 x 4 blocks: the last `cols % 4` columns of
/// the block rows, then the last `rows % 4` rows.
fn transpose_edges(src: &[f64], dst: &mut [f64], rows: usize, cols: usize) {
    let (r4, c4) = (rows / 4 * 4, cols / 4 * 4);
    for j in c4..cols {
        for i in 0..r4 {
            dst[j * rows + i] = src[i * cols + j];
        }
    }
    for i in r4..rows {
        for j in 0..cols {
            dst[j * rows + i] = src[i * cols + j];
        }
    }
}

/// `sum(x)` with eight interleaved partial sums combined in a fixed order: vectorizes
/// (a single running sum is a serial chain of dependent additions) and gives the same
/// bits for the same input on any machine and thread count.
#[inline]
pub fn sum_fixed(x: &[f64]) -> f64 {
    sum_fixed_by(x, |v| v)
}

/// `sum(f(x))` in the fixed order of [`sum_fixed`].
#[inline(always)]
pub fn sum_fixed_by(x: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for k in 0..8 {
            acc[k] += f(c[k]);
        }
    }
    for (k, &v) in chunks.remainder().iter().enumerate() {
        acc[k] += f(v);
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
}

/// `(sum(x), min(x))` in one vectorizable sweep (see [`sum_fixed`]).
///
/// The running minima are taken by a comparison and a select, not `f64::min`: a NaN
/// never replaces a running minimum either way (the sum is then NaN, which callers
/// check), but `f64::min`'s NaN rule kept these lanes scalar (3 cycles per value against
/// under 1 here).
#[inline]
pub fn sum_min_fixed(x: &[f64]) -> (f64, f64) {
    #[inline(always)]
    fn lower(m: f64, v: f64) -> f64 {
        if v < m {
            v
        } else {
            m
        }
    }
    let mut acc = [0.0f64; 8];
    let mut mn = [f64::INFINITY; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for k in 0..8 {
            acc[k] += c[k];
            mn[k] = lower(mn[k], c[k]);
        }
    }
    for (k, &v) in chunks.remainder().iter().enumerate() {
        acc[k] += v;
        mn[k] = lower(mn[k], v);
    }
    let s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    (s, mn.iter().cloned().fold(f64::INFINITY, f64::min))
}

/// Running maxima over a pair of equal-length rows: `m[k % 8] <- max(m[k % 8],
/// f(a[k], b[k]))`. The maximum of a set does not depend on the order it is taken in, so
/// eight lanes give the same result as one running maximum; each lane is a comparison and
/// a select, which skips a NaN as `f64::max` does (whose NaN rule kept a single running
/// maximum scalar: 1.5–2.9 cycles per value against 1.05–1.5 on a 64 x 64 plane).
#[inline(always)]
pub(crate) fn max_into_by(m: &mut [f64; 8], a: &[f64], b: &[f64], f: impl Fn(f64, f64) -> f64) {
    let (mut ac, mut bc) = (a.chunks_exact(8), b.chunks_exact(8));
    for (a8, b8) in (&mut ac).zip(&mut bc) {
        for k in 0..8 {
            let x = f(a8[k], b8[k]);
            if x > m[k] {
                m[k] = x;
            }
        }
    }
    for (k, (&x, &y)) in ac.remainder().iter().zip(bc.remainder()).enumerate() {
        let v = f(x, y);
        if v > m[k] {
            m[k] = v;
        }
    }
}

/// `max(0, max_i f(x_i))` by [`max_into_by`]: the same value as a fold with `f64::max`
/// from 0, NaN skipped.
#[inline(always)]
pub(crate) fn max_fixed_by(x: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut m = [0.0f64; 8];
    max_into_by(&mut m, x, x, |v, _| f(v));
    m.iter().fold(0.0f64, |a, &v| a.max(v))
}

#[cfg(test)]
mod tests {
    use super::{
        copy_short, max_fixed_by, sum_fixed, sum_min_fixed, transpose, transpose_4x4,
        transpose_with,
    };

    /// The eight-lane maximum equals the fold with `f64::max` from 0, with and without a
    /// remainder, NaN skipped, all-negative input giving 0.
    #[test]
    fn max_fixed_is_the_fold_from_zero() {
        for n in [0, 3, 8, 29, 4096] {
            let x: Vec<f64> = (0..n)
                .map(|i| ((i as f64) * 1.3).sin() * (i as f64))
                .collect();
            let want = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert_eq!(
                max_fixed_by(&x, f64::abs).to_bits(),
                want.to_bits(),
                "n = {n}"
            );
        }
        assert_eq!(
            max_fixed_by(&[-1.0, f64::NAN, -3.0, 2.5, f64::NAN], |v| v),
            2.5
        );
        assert_eq!(
            max_fixed_by(&[-1.0, -2.0], |v| v).to_bits(),
            0.0f64.to_bits()
        );
    }

    /// The sweep's minimum is `f64::min`'s over the values, its sum `sum_fixed`'s, on
    /// lengths with and without a remainder; a NaN makes the sum NaN and leaves the
    /// minimum of the other values.
    #[test]
    fn sum_min_is_the_sum_and_the_minimum() {
        for n in [1, 7, 8, 61, 4096] {
            let x: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.77).sin() + 0.1).collect();
            let (s, m) = sum_min_fixed(&x);
            assert_eq!(s.to_bits(), sum_fixed(&x).to_bits(), "n = {n}");
            assert_eq!(
                m,
                x.iter().cloned().fold(f64::INFINITY, f64::min),
                "n = {n}"
            );
        }
        let mut x = vec![2.0, -1.0, 3.0, 0.5, 4.0, 1.0, 7.0, 8.0, 9.0];
        x[2] = f64::NAN;
        let (s, m) = sum_min_fixed(&x);
        assert!(s.is_nan());
        assert_eq!(m, -1.0);
        x[1] = f64::NAN;
        assert_eq!(sum_min_fixed(&x).1, 0.5);
    }

    /// Both transposes (the one the build uses and the portable one) move every value
    /// to its place, on square, ragged and degenerate shapes.
    #[test]
    fn transpose_moves_every_value_to_its_place() {
        for (rows, cols) in [(64, 64), (7, 5), (8, 12), (13, 4), (1, 9), (9, 1), (4, 4)] {
            let src: Vec<f64> = (0..rows * cols).map(|v| v as f64 + 0.25).collect();
            let mut want = vec![0.0; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    want[j * rows + i] = src[i * cols + j];
                }
            }
            let (mut a, mut b) = (vec![f64::NAN; rows * cols], vec![f64::NAN; rows * cols]);
            transpose(&src, &mut a, rows, cols);
            transpose_with(&src, &mut b, rows, cols, |s, d, i0, j0| {
                transpose_4x4(s, d, rows, cols, i0, j0)
            });
            assert_eq!(a, want, "{rows} x {cols}");
            assert_eq!(b, want, "{rows} x {cols} (portable)");
        }
    }

    /// Both paths copy every value: the inline one (length `N`) and the out-of-line one
    /// (shorter runs, as at a ragged block edge).
    #[test]
    fn copy_short_copies_full_and_short_runs() {
        let src: Vec<f64> = (0..8).map(|i| i as f64 + 0.5).collect();
        for len in [8, 5, 1] {
            let mut dst = vec![-1.0; len];
            copy_short::<8>(&mut dst, &src[..len]);
            assert_eq!(dst, src[..len]);
        }
    }
}
