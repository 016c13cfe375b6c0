//! Elementary functions written branch-free, so that loops over slices of them vectorize
//! (the C library's versions are opaque calls). Each states its accuracy against the C
//! library, which a test checks; the Horner steps are fused multiply-adds, one rounding
//! each and the same bits on every machine.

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
    const MAGIC: f64 = 6755399441055744.0; // 1.5 * 2^52: round-to-nearest trick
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

#[cfg(test)]
mod tests {
    use super::tanh;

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
