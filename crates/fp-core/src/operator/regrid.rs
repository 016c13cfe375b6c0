//! Conservative, positive remap of cell averages from one uniform grid to another along
//! one axis (the frame change of the moving grid, [`crate::frame`], and the lab-frame
//! output marginals).
//!
//! **Problem.** Given cell averages `q_i` of a density on the cells
//! `[x_i, x_{i+1}]`, `x_i = a + i h` (`n` cells), find the averages `r_j` on the cells
//! `[y_j, y_{j+1}]`, `y_j = b + j k` (`m` cells) of another uniform grid, such that the
//! mass in the overlap is kept exactly and `r >= 0` whenever `q >= 0`. Outside
//! `[x_0, x_n]` the density is zero.
//!
//! **Discretization (remap through the primitive).** The primitive
//! `F(x) = int_{x_0}^x p` is known exactly at the source faces, `F_i = h sum_{l<i} q_l`.
//! Between faces it is interpolated by the cubic Hermite polynomial with node values
//! `F_i` and node slopes `m_i`, the fourth-order face value of the density
//!
//! ```text
//! m_i = ( 7 (q_{i-1} + q_i) - (q_{i-2} + q_{i+1}) ) / 12        (ghost cells beyond the edges = 0)
//! ```
//!
//! and the new averages are the exact differences `r_j = (F(y_{j+1}) - F(y_j)) / k`. The
//! differences telescope, so the mass in `[y_0, y_m]` is `F(y_m) - F(y_0)` exactly: the
//! remap is conservative to round-off when the new grid covers the old support, and the
//! mass of the source outside the new grid is returned as `lost`.
//!
//! **Positivity (monotone primitive).** With `positive`, `F` is made non-decreasing
//! (a non-negative density has a non-decreasing primitive): slopes are clipped at 0 and,
//! interval by interval, the Fritsch–Carlson condition `m_i, m_{i+1} <= 3 q_i`
//! (`m = 0` at both ends of an empty cell) is enforced by lowering slopes only. A
//! monotone cubic Hermite interpolant then has non-decreasing values, so every
//! `r_j >= 0`; the evaluated primitive is additionally passed through a running maximum
//! so round-off in the cubic cannot produce a `-1e-17`. Without `positive` (the signed
//! telegraph rate) the slopes are left alone.
//!
//! **Order.** Hermite interpolation with fourth-order slopes gives `F` to `O(h^4)`, so the
//! averages are third order in `h` where the limiter is inactive (smooth positive
//! densities); it acts only where a cell average is small next to its neighbours (the
//! tails), where it lowers the order locally to one, as every positive remap does.
//! No stability condition: the remap is a projection, applied between steps. A shift by a
//! whole number of cells of the same width is done as the exact copy.
//!
//! References: F. N. Fritsch, R. E. Carlson, SIAM J. Numer. Anal. 17 (1980) 238–246
//! (monotone piecewise cubic interpolation); P. Colella, P. R. Woodward, J. Comput.
//! Phys. 54 (1984) 174–201 (the fourth-order face value of PPM); M. Zerroukat, N. Wood,
//! A. Staniforth, Q. J. R. Meteorol. Soc. 128 (2002) 2801–2820 (remapping through the
//! cumulative mass).

/// Order in the cell size this operator is built for: monotone cubic Hermite primitive with
/// fourth-order node slopes: third order in the cell width where the limiter is inactive.
pub const SPACE_ORDER: f64 = 3.0;

/// Scratch buffers of the 1D remap.
#[derive(Debug, Default, Clone)]
pub struct RegridWork {
    prim: Vec<f64>,
    slope: Vec<f64>,
    /// Per lane: the primitive at the last face, at the first, and at the current one;
    /// zeros (the ghost cells).
    prev: Vec<f64>,
    first: Vec<f64>,
    cur: Vec<f64>,
    zero: Vec<f64>,
}

/// A uniform 1D grid: `n` cells of width `d` from `lo`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    pub lo: f64,
    pub d: f64,
    pub n: usize,
}

impl Line {
    pub fn hi(&self) -> f64 {
        self.lo + self.n as f64 * self.d
    }
}

/// Remap the averages `src` on `from` to `dst` on `to` (see the module doc). Returns the
/// mass (`sum q h`) of the source outside `[to.lo, to.hi]`. The one-line case of
/// [`regrid_lanes`].
///
/// # Panics
/// If the lengths do not match the lines.
#[track_caller]
pub fn regrid_line(
    src: &[f64],
    from: Line,
    dst: &mut [f64],
    to: Line,
    positive: bool,
    w: &mut RegridWork,
) -> f64 {
    assert_eq!(src.len(), from.n, "regrid: source length");
    assert_eq!(dst.len(), to.n, "regrid: destination length");
    let mut lost = [0.0];
    regrid_lanes(src, 1, from, dst, to, positive, w, &mut lost);
    lost[0]
}

/// Where the cubic primitive of a line on `from` is evaluated at `y`: before the line (0),
/// beyond it (the line's total), or in cell `k` at the Hermite weights
/// `(h00, h10, h01, h11)` of its fraction `t`. The same for every line on `from`.
enum At {
    Before,
    Beyond,
    Cell(usize, [f64; 4]),
}

fn locate(from: Line, y: f64) -> At {
    let (n, h) = (from.n, from.d);
    let u = (y - from.lo) / h;
    if u <= 0.0 {
        return At::Before;
    }
    if u >= n as f64 {
        return At::Beyond;
    }
    let k = (u.floor() as usize).min(n - 1);
    let t = u - k as f64;
    let (t2, t3) = (t * t, t * t * t);
    let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
    let h10 = t3 - 2.0 * t2 + t;
    let h01 = -2.0 * t3 + 3.0 * t2;
    let h11 = t3 - t2;
    At::Cell(k, [h00, h10, h01, h11])
}

/// [`regrid_line`] of `nl` lines that share `from` and `to`, laid out `[cell][lane]`:
/// `src` holds `from.n * nl` values, `dst` receives `to.n * nl`, and `lost[l]` the mass
/// line `l` loses. The geometry (the whole-cell shift test, where each new face falls
/// and its Hermite weights) is worked out once for all lines, and every per-line
/// operation is a loop over the lanes, each lane doing the one-line arithmetic in its
/// order: bitwise the results of the lines remapped one by one.
///
/// # Panics
/// If the lengths do not match the lines and `nl`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn regrid_lanes(
    src: &[f64],
    nl: usize,
    from: Line,
    dst: &mut [f64],
    to: Line,
    positive: bool,
    w: &mut RegridWork,
    lost: &mut [f64],
) {
    assert_eq!(src.len(), from.n * nl, "regrid: source length");
    assert_eq!(dst.len(), to.n * nl, "regrid: destination length");
    assert_eq!(lost.len(), nl, "regrid: one lost mass per line");
    if nl == 0 {
        return;
    }
    let n = from.n;
    let h = from.d;
    let row = |i: usize| -> std::ops::Range<usize> { i * nl..(i + 1) * nl };
    // Same cells shifted by a whole number of cells: the remap is the exact copy.
    let k = (to.lo - from.lo) / h;
    let kr = k.round();
    if (to.d - h).abs() <= 1e-12 * h && (k - kr).abs() <= 1e-9 && kr.abs() < 1e15 {
        let k = kr as i64;
        let kept = &mut w.cur;
        kept.clear();
        kept.resize(nl, 0.0);
        for (j, r) in dst.chunks_exact_mut(nl).enumerate() {
            let i = j as i64 + k;
            if i >= 0 && (i as usize) < n {
                r.copy_from_slice(&src[row(i as usize)]);
            } else {
                r.fill(0.0);
            }
            for (kp, &v) in kept.iter_mut().zip(r.iter()) {
                *kp += v;
            }
        }
        for (l, (lo, &kp)) in lost.iter_mut().zip(kept.iter()).enumerate() {
            let total: f64 = src.chunks_exact(nl).map(|q| q[l]).sum();
            *lo = (total - kp) * h;
        }
        return;
    }
    // The primitive at the source faces, `(n + 1) x nl`.
    let prim = &mut w.prim;
    prim.clear();
    prim.resize((n + 1) * nl, 0.0);
    for i in 0..n {
        let (done, next) = prim.split_at_mut((i + 1) * nl);
        let (p0, q) = (&done[i * nl..], &src[row(i)]);
        for ((p1, &p0), &q) in next[..nl].iter_mut().zip(p0).zip(q) {
            *p1 = p0 + q * h;
        }
    }
    // The node slopes, with zero ghost cells beyond the edges.
    let zero = &mut w.zero;
    zero.clear();
    zero.resize(nl, 0.0);
    let zero = &w.zero;
    let q = |i: isize| -> &[f64] {
        if i < 0 || i >= n as isize {
            zero
        } else {
            &src[row(i as usize)]
        }
    };
    let slope = &mut w.slope;
    slope.clear();
    slope.resize((n + 1) * nl, 0.0);
    for (i, out) in slope.chunks_exact_mut(nl).enumerate() {
        let i = i as isize;
        let (qa, qb, qc, qd) = (q(i - 2), q(i - 1), q(i), q(i + 1));
        let quads = qa.iter().zip(qb).zip(qc).zip(qd);
        for (o, (((&qa, &qb), &qc), &qd)) in out.iter_mut().zip(quads) {
            let m = (7.0 * (qb + qc) - (qa + qd)) / 12.0;
            *o = if positive { m.max(0.0) } else { m };
        }
    }
    if positive {
        for i in 0..n {
            let (lo, hi) = slope[i * nl..(i + 2) * nl].split_at_mut(nl);
            for ((a, b), &s) in lo.iter_mut().zip(hi.iter_mut()).zip(&src[row(i)]) {
                if s <= 0.0 {
                    *a = 0.0;
                    *b = 0.0;
                } else {
                    *a = a.min(3.0 * s);
                    *b = b.min(3.0 * s);
                }
            }
        }
    }
    let (prim, slope) = (&w.prim, &w.slope);
    let total = &prim[n * nl..];
    // The primitive of every lane at `y` into `out`.
    let eval = |y: f64, out: &mut [f64]| match locate(from, y) {
        At::Before => out.fill(0.0),
        At::Beyond => out.copy_from_slice(total),
        At::Cell(k, [h00, h10, h01, h11]) => {
            let (p0, p1) = (
                &prim[k * nl..(k + 1) * nl],
                &prim[(k + 1) * nl..(k + 2) * nl],
            );
            let (s0, s1) = (
                &slope[k * nl..(k + 1) * nl],
                &slope[(k + 1) * nl..(k + 2) * nl],
            );
            let nodes = p0.iter().zip(s0).zip(p1).zip(s1);
            for (o, (((&p0, &s0), &p1), &s1)) in out.iter_mut().zip(nodes) {
                *o = p0 * h00 + h * s0 * h10 + p1 * h01 + h * s1 * h11;
            }
        }
    };
    let (prev, first, cur) = (&mut w.prev, &mut w.first, &mut w.cur);
    for v in [&mut *prev, &mut *first, &mut *cur] {
        v.clear();
        v.resize(nl, 0.0);
    }
    eval(to.lo, prev);
    first.copy_from_slice(prev);
    let inv = 1.0 / to.d;
    for (j, r) in dst.chunks_exact_mut(nl).enumerate() {
        eval(to.lo + (j + 1) as f64 * to.d, cur);
        for ((r, f), p) in r.iter_mut().zip(cur.iter_mut()).zip(prev.iter_mut()) {
            if positive && *f < *p {
                *f = *p;
            }
            *r = (*f - *p) * inv;
            *p = *f;
        }
    }
    for (((lo, &t), &p), &f0) in lost
        .iter_mut()
        .zip(total)
        .zip(prev.iter())
        .zip(first.iter())
    {
        *lo = t - (p - f0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The remap of one line written out on its own, cell by cell: the reference
    /// [`regrid_lanes`] is held to.
    fn reference_line(
        src: &[f64],
        from: Line,
        dst: &mut [f64],
        to: Line,
        positive: bool,
        w: &mut RegridWork,
    ) -> f64 {
        let n = from.n;
        let h = from.d;
        // Same cells shifted by a whole number of cells: the remap is the exact copy.
        let k = (to.lo - from.lo) / h;
        let kr = k.round();
        if (to.d - h).abs() <= 1e-12 * h && (k - kr).abs() <= 1e-9 && kr.abs() < 1e15 {
            let k = kr as i64;
            let mut kept = 0.0;
            for (j, r) in dst.iter_mut().enumerate() {
                let i = j as i64 + k;
                *r = if i >= 0 && (i as usize) < n {
                    src[i as usize]
                } else {
                    0.0
                };
                kept += *r;
            }
            let total: f64 = src.iter().sum();
            return (total - kept) * h;
        }
        w.prim.clear();
        w.prim.push(0.0);
        let mut acc = 0.0;
        for &q in src {
            acc += q * h;
            w.prim.push(acc);
        }
        let total = acc;
        let q = |i: isize| -> f64 {
            if i < 0 || i >= n as isize {
                0.0
            } else {
                src[i as usize]
            }
        };
        w.slope.clear();
        for i in 0..=n as isize {
            let m = (7.0 * (q(i - 1) + q(i)) - (q(i - 2) + q(i + 1))) / 12.0;
            w.slope.push(if positive { m.max(0.0) } else { m });
        }
        if positive {
            for i in 0..n {
                let s = src[i];
                if s <= 0.0 {
                    w.slope[i] = 0.0;
                    w.slope[i + 1] = 0.0;
                } else {
                    w.slope[i] = w.slope[i].min(3.0 * s);
                    w.slope[i + 1] = w.slope[i + 1].min(3.0 * s);
                }
            }
        }
        let prim = &w.prim;
        let slope = &w.slope;
        let eval = |y: f64| -> f64 {
            let u = (y - from.lo) / h;
            if u <= 0.0 {
                return 0.0;
            }
            if u >= n as f64 {
                return total;
            }
            let k = (u.floor() as usize).min(n - 1);
            let t = u - k as f64;
            let (t2, t3) = (t * t, t * t * t);
            let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
            let h10 = t3 - 2.0 * t2 + t;
            let h01 = -2.0 * t3 + 3.0 * t2;
            let h11 = t3 - t2;
            prim[k] * h00 + h * slope[k] * h10 + prim[k + 1] * h01 + h * slope[k + 1] * h11
        };
        let mut f_prev = eval(to.lo);
        let f_first = f_prev;
        let inv = 1.0 / to.d;
        for (j, r) in dst.iter_mut().enumerate() {
            let mut f = eval(to.lo + (j + 1) as f64 * to.d);
            if positive && f < f_prev {
                f = f_prev;
            }
            *r = (f - f_prev) * inv;
            f_prev = f;
        }
        total - (f_prev - f_first)
    }

    /// Lines remapped together are each line remapped alone, bit for bit: 1, 3 and 65
    /// lanes; a whole-cell shift (the exact copy), fractional shifts and a new cell width,
    /// grids covering part of the old one; positive and signed remaps of lines with zero
    /// and negative cells; the lost masses too.
    #[test]
    fn lanes_are_lines_remapped_alone() {
        let from = Line {
            lo: -1.0,
            d: 0.125,
            n: 17,
        };
        let tos = [
            Line {
                lo: -0.75,
                d: 0.125,
                n: 17,
            },
            Line {
                lo: -0.93,
                d: 0.125,
                n: 17,
            },
            Line {
                lo: -1.2,
                d: 0.11,
                n: 21,
            },
            Line {
                lo: -0.4,
                d: 0.15,
                n: 6,
            },
        ];
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut u = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut w = RegridWork::default();
        for nl in [1, 3, 65] {
            // Cell by cell, lane by lane: smooth bumps with empty and negative cells.
            let mut src = vec![0.0; from.n * nl];
            for l in 0..nl {
                let (c, a) = (u() * 2.0 - 1.0, 0.5 + u());
                for i in 0..from.n {
                    let x = from.lo + (i as f64 + 0.5) * from.d - c;
                    let v = a * (-8.0 * x * x).exp();
                    src[i * nl + l] = match (i + l) % 7 {
                        0 => 0.0,
                        3 if l % 2 == 1 => -0.1 * v,
                        _ => v,
                    };
                }
            }
            for to in tos {
                for positive in [true, false] {
                    let mut dst = vec![f64::NAN; to.n * nl];
                    let mut lost = vec![f64::NAN; nl];
                    regrid_lanes(&src, nl, from, &mut dst, to, positive, &mut w, &mut lost);
                    for l in 0..nl {
                        let line: Vec<f64> = (0..from.n).map(|i| src[i * nl + l]).collect();
                        let mut want = vec![0.0; to.n];
                        let lw = reference_line(&line, from, &mut want, to, positive, &mut w);
                        let got: Vec<u64> = (0..to.n).map(|j| dst[j * nl + l].to_bits()).collect();
                        let want: Vec<u64> = want.iter().map(|v| v.to_bits()).collect();
                        assert_eq!(got, want, "nl {nl} to {to:?} positive {positive} lane {l}");
                        assert_eq!(lost[l].to_bits(), lw.to_bits(), "lost, lane {l}");
                    }
                }
            }
        }
    }

    fn averages(f: impl Fn(f64) -> f64, l: Line) -> Vec<f64> {
        // Simpson on 16 sub-intervals per cell.
        (0..l.n)
            .map(|i| {
                let a = l.lo + i as f64 * l.d;
                let s = 16;
                let hh = l.d / s as f64;
                let mut acc = f(a) + f(a + l.d);
                for k in 1..s {
                    acc += f(a + k as f64 * hh) * if k % 2 == 1 { 4.0 } else { 2.0 };
                }
                acc * hh / 3.0 / l.d
            })
            .collect()
    }

    #[test]
    fn conserves_and_stays_positive() {
        let g = |x: f64| (-0.5 * (x / 0.3).powi(2)).exp();
        let from = Line {
            lo: -2.0,
            d: 0.1,
            n: 40,
        };
        let to = Line {
            lo: -2.3,
            d: 0.137,
            n: 37,
        };
        let q = averages(g, from);
        let mut r = vec![0.0; to.n];
        let lost = regrid_line(&q, from, &mut r, to, true, &mut RegridWork::default());
        let m0: f64 = q.iter().sum::<f64>() * from.d;
        let m1: f64 = r.iter().sum::<f64>() * to.d;
        assert!(lost.abs() < 1e-15, "{lost}");
        assert!((m0 - m1).abs() < 1e-14 * m0, "{m0} {m1}");
        assert!(r.iter().all(|&v| v >= 0.0));
    }

    #[test]
    fn third_order_on_a_smooth_density() {
        let g = |x: f64| (-0.5 * (x / 0.5).powi(2)).exp();
        let mut errs = Vec::new();
        for n in [20usize, 40, 80] {
            let from = Line {
                lo: -3.0,
                d: 6.0 / n as f64,
                n,
            };
            let to = Line {
                lo: -2.9,
                d: 5.7 / n as f64,
                n,
            };
            let q = averages(g, from);
            let exact = averages(g, to);
            let mut r = vec![0.0; n];
            regrid_line(&q, from, &mut r, to, true, &mut RegridWork::default());
            let e = r
                .iter()
                .zip(&exact)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            errs.push(e);
        }
        let o1 = (errs[0] / errs[1]).log2();
        let o2 = (errs[1] / errs[2]).log2();
        assert!(
            o1 > SPACE_ORDER - 0.4 && o2 > SPACE_ORDER - 0.4,
            "orders {o1} {o2} errors {errs:?}"
        );
    }

    #[test]
    fn reports_the_mass_outside_the_new_grid() {
        let from = Line {
            lo: 0.0,
            d: 1.0,
            n: 4,
        };
        let to = Line {
            lo: 2.0,
            d: 1.0,
            n: 2,
        };
        let q = [1.0, 1.0, 1.0, 1.0];
        let mut r = [0.0; 2];
        let lost = regrid_line(&q, from, &mut r, to, true, &mut RegridWork::default());
        assert!((lost - 2.0).abs() < 1e-14);
        assert!((r[0] + r[1] - 2.0).abs() < 1e-14);
    }
}
