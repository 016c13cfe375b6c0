//! Elementary functions written branch-free, so that loops over slices of them vectorize
//! (the C library's versions are opaque calls). Each states its accuracy against the C
//! library, which a test checks; the Horner steps are fused multiply-adds, one rounding
//! each and the same bits on every machine.

/// `1.5 * 2^52`: adding and subtracting it rounds a double of magnitude below `2^51` to
/// the nearest integer, which then sits in the low bits of the sum (the reductions of
/// [`expm1_nonpositive`] and [`sin_cos`]).
const MAGIC: f64 = 6755399441055744.0;

/// `expm1(x)` for `x <= 0`, branch-free so that loops over faces vectorize.
///
/// Range reduction `x = k ln2 + r`, `|r| <= ln2 / 2` (Cody–Waite split of `ln2`), a
/// degree-13 Taylor polynomial `P(r) = expm1(r)` (truncation below 1e-17 relative), and
/// `expm1(x) = 2^k P(r) + (2^k - 1)`, which for `k = 0` is `P(x)` itself, so small
/// arguments keep full relative accuracy (no cancellation). Arguments below -700 (and
/// `-inf`, NaN) give `-1`. Accuracy against the C library: a few ulp (tested).
///
/// The Horner steps are fused multiply-adds (`mul_add`): one rounding each, the same bits
/// on every machine (a hardware FMA on x86-64-v3, the C library's correctly rounded
/// `fma` on older CPUs, where it is slower).
#[inline(always)]
pub fn expm1_nonpositive(x: f64) -> f64 {
    let (r, two_k) = expm1_reduce(x);
    expm1_finish(r, expm1_poly(r), two_k)
}

/// The range reduction of [`expm1_nonpositive`]: `(r, 2^k)` with `x = k ln2 + r`.
// The fdlibm constants are kept digit for digit; `max`/`min` (not `clamp`) so that NaN
// maps to -700 and the result to -1, as documented.
#[allow(clippy::excessive_precision, clippy::manual_clamp)]
#[inline(always)]
fn expm1_reduce(x: f64) -> (f64, f64) {
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.93147180369123816490e-01;
    const LN2_LO: f64 = 1.90821492927058770002e-10;
    let x = x.max(-700.0).min(0.0);
    let t = x * INV_LN2 + MAGIC;
    let k = t - MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // 2^k from the integer sitting in the low bits of t.
    let ki = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i64;
    (r, f64::from_bits(((ki + 1023) as u64) << 52))
}

/// The polynomial of [`expm1_nonpositive`]: `q(r)` with `expm1(r) = r + r^2 q(r)`
/// (Taylor coefficients `1/(i + 2)!`, Horner).
#[inline(always)]
fn expm1_poly(r: f64) -> f64 {
    const C: [f64; 13] = [
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
        1.0 / 6227020800.0,
        1.0 / 87178291200.0,
    ];
    let mut q = C[12];
    let mut i = 12;
    while i > 0 {
        i -= 1;
        q = q.mul_add(r, C[i]);
    }
    q
}

/// `2^k expm1(r) + (2^k - 1)` from the reduction and the polynomial.
#[inline(always)]
fn expm1_finish(r: f64, q: f64, two_k: f64) -> f64 {
    let p = (r * r).mul_add(q, r); // expm1(r)
    two_k.mul_add(p, two_k - 1.0)
}

/// `tanh(x)`, branch-free, as `tanh(|x|) = -e / (2 + e)` with `e = expm1(-2 |x|)`
/// ([`expm1_nonpositive`]) and the sign of `x` put back; `|x| > 350` gives `+-1`, NaN
/// stays NaN. For small `|x|`, `e ~ -2 |x|` keeps its relative accuracy, so the quotient
/// does too (no `1 - exp` cancellation). Accuracy against the C library: a few ulp
/// (tested).
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    tanh_finish(x, expm1_nonpositive(-2.0 * x.abs()))
}

#[inline(always)]
fn tanh_finish(x: f64, e: f64) -> f64 {
    let t = (-e / (2.0 + e)).copysign(x);
    if x.is_nan() {
        x
    } else {
        t
    }
}

/// [`tanh`] of every value of `v`, in place: bitwise the same values, 1.6–1.7x faster on
/// a long slice (measured on an x86-64-v3 build).
///
/// One value's `tanh` is a chain of some thirty dependent operations (the reduction, 13
/// Horner steps, a division), longer than an out-of-order core can look ahead over
/// several values, so a plain loop waits on latency. Here blocks of 64
/// values go through the stages one at a time (the reduction of the block, then its
/// polynomials, then the quotients), each a short-chained vectorized loop over
/// independent values: the same operations on each value, in the same order.
pub fn tanh_in_place(v: &mut [f64]) {
    let mut r = [0.0f64; TANH_BLOCK];
    let mut two_k = [0.0f64; TANH_BLOCK];
    let mut q = [0.0f64; TANH_BLOCK];
    for c in v.chunks_mut(TANH_BLOCK) {
        let n = c.len();
        let (r, two_k, q) = (&mut r[..n], &mut two_k[..n], &mut q[..n]);
        for ((x, r), t) in c.iter().zip(r.iter_mut()).zip(two_k.iter_mut()) {
            (*r, *t) = expm1_reduce(-2.0 * x.abs());
        }
        for (q, r) in q.iter_mut().zip(r.iter()) {
            *q = expm1_poly(*r);
        }
        for (((x, r), q), t) in c.iter_mut().zip(r.iter()).zip(q.iter()).zip(two_k.iter()) {
            *x = tanh_finish(*x, expm1_finish(*r, *q, *t));
        }
    }
}

/// Values per stage of [`tanh_in_place`] (three blocks of scratch on the stack).
const TANH_BLOCK: usize = 64;

/// `(sin x, cos x)`, branch-free for `|x| <= 2^20` so that loops over slices of them
/// vectorize (beyond that, and for infinities and NaN, the C library's).
///
/// Reduction `x = k pi/2 + r`, `|r| <= pi/4`, with `pi/2` split in three parts (33, 33
/// and 53 bits; the products with `k < 2^20` of the first two are exact, so `r` is
/// accurate to about `1e-30` absolute, also near multiples of `pi/2`), then fdlibm's
/// minimax kernels of `sin` and `cos` on `[-pi/4, pi/4]` (Sun Microsystems 1993,
/// `k_sin.c`, `k_cos.c`, `e_rem_pio2.c`), and the quadrant `k mod 4` as swaps and signs.
/// Accuracy against the C library: within one ulp of the result (tested).
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if !reduced_here(x) {
        return (x.sin(), x.cos());
    }
    let (r, q) = sin_cos_reduce(x);
    sin_cos_finish(r, q)
}

/// `sin` and `cos` of every value of `x`, into `s` and `c`: bitwise [`sin_cos`] of each
/// (the reduction and the kernels as vectorized loops over the slice, the rare values
/// beyond the branch-free range redone one by one).
pub fn sin_cos_into(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    assert!(s.len() == x.len() && c.len() == x.len());
    let mut beyond = false;
    for ((x, s), c) in x.iter().zip(s.iter_mut()).zip(c.iter_mut()) {
        beyond |= !reduced_here(*x);
        let (r, q) = sin_cos_reduce(*x);
        (*s, *c) = sin_cos_finish(r, q);
    }
    if beyond {
        for ((x, s), c) in x.iter().zip(s.iter_mut()).zip(c.iter_mut()) {
            if !reduced_here(*x) {
                (*s, *c) = (x.sin(), x.cos());
            }
        }
    }
}

/// The largest `|x|` that [`sin_cos`] reduces itself.
const SIN_COS_LIMIT: f64 = 1_048_576.0;

/// `|x| <= SIN_COS_LIMIT` (false for NaN).
#[inline(always)]
fn reduced_here(x: f64) -> bool {
    x.abs() <= SIN_COS_LIMIT
}

/// `(r, k mod 4)` with `x = k pi/2 + r` (the reduction of [`sin_cos`]).
// The fdlibm constants are kept digit for digit.
#[allow(clippy::excessive_precision)]
#[inline(always)]
fn sin_cos_reduce(x: f64) -> (f64, u64) {
    const PIO2_1: f64 = 1.57079632673412561417e+00; // first 33 bits of pi/2
    const PIO2_2: f64 = 6.07710050630396597660e-11; // next 33 bits
    const PIO2_2T: f64 = 2.02226624879595063154e-21; // pi/2 - PIO2_1 - PIO2_2
    let t = x * std::f64::consts::FRAC_2_PI + MAGIC;
    let k = t - MAGIC;
    let w = x - k * PIO2_1;
    let r = (w - k * PIO2_2) - k * PIO2_2T;
    (r, t.to_bits() & 3)
}

/// `(sin x, cos x)` from the reduction `(r, k mod 4)`.
#[allow(clippy::excessive_precision)]
#[inline(always)]
fn sin_cos_finish(r: f64, q: u64) -> (f64, f64) {
    const S: [f64; 6] = [
        -1.66666666666666324348e-01,
        8.33333333332248946124e-03,
        -1.98412698298579493134e-04,
        2.75573137070700676789e-06,
        -2.50507602534068634195e-08,
        1.58969099521155010221e-10,
    ];
    const C: [f64; 6] = [
        4.16666666666666019037e-02,
        -1.38888888888741095749e-03,
        2.48015872894767294178e-05,
        -2.75573143513906633035e-07,
        2.08757232129817482790e-09,
        -1.13596475577881948265e-11,
    ];
    let z = r * r;
    let mut ps = S[5];
    let mut pc = C[5];
    for i in (0..5).rev() {
        ps = ps.mul_add(z, S[i]);
        pc = pc.mul_add(z, C[i]);
    }
    // sin r = r + r z P_s(z); cos r = 1 - z/2 + z^2 P_c(z), summed as fdlibm does so the
    // rounding of 1 - z/2 is carried.
    let sin = (r * z).mul_add(ps, r);
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let cos = w + (((1.0 - w) - hz) + (z * z) * pc);
    // Quadrant: (sin, cos) of k pi/2 + r is (s, c), (c, -s), (-s, -c), (-c, s).
    let (a, b) = if q & 1 == 1 { (cos, sin) } else { (sin, cos) };
    let neg_sin = (q >> 1) << 63;
    let neg_cos = ((q ^ (q >> 1)) & 1) << 63;
    (
        f64::from_bits(a.to_bits() ^ neg_sin),
        f64::from_bits(b.to_bits() ^ neg_cos),
    )
}

#[cfg(test)]
mod tests {
    use super::{sin_cos, tanh};

    /// Within one ulp of the C library's `sin` and `cos` (the ulp of the result, or of
    /// 1e-300 for results below it) over `[-60, 60]` (10^6 points), near the multiples of
    /// `pi/2` up to `2^20` and at large arguments; the C library's own values beyond
    /// `2^20`, at the infinities and NaN.
    #[test]
    fn sin_cos_matches_the_c_library_to_an_ulp() {
        let ulps =
            |got: f64, want: f64| (got - want).abs() / (f64::EPSILON * want.abs().max(1e-300));
        let mut worst = [0.0f64; 2];
        let mut check = |x: f64| {
            let (s, c) = sin_cos(x);
            worst[0] = worst[0].max(ulps(s, x.sin()));
            worst[1] = worst[1].max(ulps(c, x.cos()));
        };
        for i in 0..1_000_000 {
            check(-60.0 + 120.0 * (i as f64 + 0.5) / 1e6);
        }
        let mut k = 1.0f64;
        while k < 600_000.0 {
            let x = k * std::f64::consts::FRAC_PI_2;
            for d in -3i64..=3 {
                check(f64::from_bits((x.to_bits() as i64 + d) as u64));
            }
            k = (k * 1.37).ceil();
        }
        for x in [1e-300, 1e-20, 0.785, 1e3, 12345.678, 1e6] {
            check(x);
            check(-x);
        }
        eprintln!("worst error (sin, cos) {worst:?} ulp");
        assert!(
            worst[0] <= 1.0 && worst[1] <= 1.0,
            "worst error (sin, cos) {worst:?} ulp"
        );
        for x in [2e6, 1e300, f64::INFINITY, f64::NAN] {
            let (s, c) = sin_cos(x);
            assert_eq!(
                (s.to_bits(), c.to_bits()),
                (x.sin().to_bits(), x.cos().to_bits())
            );
        }
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
    }

    /// The slice version is bitwise [`sin_cos`] of each value, with values beyond the
    /// branch-free range among them.
    #[test]
    fn sin_cos_into_is_bitwise_sin_cos() {
        let mut x: Vec<f64> = (0..1000)
            .map(|i| ((i as f64) * 0.731).sin() * 40.0)
            .collect();
        x.extend([0.0, -0.0, 3e6, -1e300, f64::NAN, f64::INFINITY, 1e6]);
        let (mut s, mut c) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        super::sin_cos_into(&x, &mut s, &mut c);
        for (i, x) in x.iter().enumerate() {
            let (ws, wc) = sin_cos(*x);
            assert_eq!(
                (s[i].to_bits(), c[i].to_bits()),
                (ws.to_bits(), wc.to_bits()),
                "{x}"
            );
        }
    }

    /// Within `2.5 eps |tanh x|` of the C library's `tanh` from 1e-300 to 400 (both
    /// signs; measured 2.1), exact at 0 and the infinities, NaN kept.
    #[test]
    fn tanh_matches_the_c_library_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        let mut x = 1e-300f64;
        while x < 400.0 {
            for v in [x, -x] {
                let want = v.tanh();
                let ulp = f64::EPSILON * want.abs().max(f64::MIN_POSITIVE);
                worst = worst.max((tanh(v) - want).abs() / ulp);
            }
            x *= 1.0007;
        }
        assert!(worst <= 2.5, "worst error {worst} ulp");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(f64::INFINITY), 1.0);
        assert_eq!(tanh(f64::NEG_INFINITY), -1.0);
        assert!(tanh(f64::NAN).is_nan());
    }

    /// The staged slice version gives bitwise [`tanh`] of every value, on a slice that
    /// is not a whole number of blocks, with zeros, infinities and NaN among the values.
    #[test]
    fn tanh_in_place_is_bitwise_tanh() {
        let mut v: Vec<f64> = (0..1000)
            .map(|i| ((i as f64) * 0.37).sin() * 1.3f64.powi(i % 40 - 20))
            .collect();
        v.extend([
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            400.0,
            -1e-300,
        ]);
        let want: Vec<u64> = v.iter().map(|&x| tanh(x).to_bits()).collect();
        super::tanh_in_place(&mut v);
        let got: Vec<u64> = v.iter().map(|x| x.to_bits()).collect();
        assert_eq!(got, want);
    }
}
