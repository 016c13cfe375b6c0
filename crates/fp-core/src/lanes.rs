//! Four records of three doubles (a `VelDiffusion`, a Cholesky factor `[f64; 3]`) moved
//! between memory, where they are twelve consecutive doubles, and three AVX registers
//! holding one entry of the four records each: a 3 x 4 transpose in registers, three
//! vector loads or stores instead of twelve scalar ones. Moves only, so the values keep
//! their bits.

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use std::arch::x86_64::*;

/// The records `a, b, c, d` at `src` (`a0 a1 a2 b0 ... d2`) as
/// `(a0 b0 c0 d0), (a1 b1 c1 d1), (a2 b2 c2 d2)`.
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `src` must point to twelve readable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn load3x4(src: *const f64) -> [__m256d; 3] {
    // v0 = (a0 a1 a2 b0), v1 = (b1 b2 c0 c1), v2 = (c2 d0 d1 d2).
    let (v0, v1, v2) = (
        _mm256_loadu_pd(src),
        _mm256_loadu_pd(src.add(4)),
        _mm256_loadu_pd(src.add(8)),
    );
    // p = (a0 a1 c0 c1), q = (a2 b0 c2 d0), r = (b1 b2 d1 d2).
    let p = _mm256_permute2f128_pd::<0x30>(v0, v1);
    let q = _mm256_permute2f128_pd::<0x21>(v0, v2);
    let r = _mm256_permute2f128_pd::<0x30>(v1, v2);
    [
        _mm256_shuffle_pd::<0b1010>(p, q),
        _mm256_shuffle_pd::<0b0101>(p, r),
        _mm256_shuffle_pd::<0b1010>(q, r),
    ]
}

/// The inverse of [`load3x4`]: entries `e0 = (a0 b0 c0 d0)`, `e1`, `e2` written as the
/// records `a0 a1 a2 b0 ... d2` at `dst`.
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `dst` must point to twelve writable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn store3x4(dst: *mut f64, [e0, e1, e2]: [__m256d; 3]) {
    // p = (a0 a1 c0 c1), q = (a2 b0 c2 d0), r = (b1 b2 d1 d2) again.
    let p = _mm256_shuffle_pd::<0b0000>(e0, e1);
    let q = _mm256_shuffle_pd::<0b1010>(e2, e0);
    let r = _mm256_shuffle_pd::<0b1111>(e1, e2);
    _mm256_storeu_pd(dst, _mm256_permute2f128_pd::<0x20>(p, q));
    _mm256_storeu_pd(dst.add(4), _mm256_permute2f128_pd::<0x30>(r, p));
    _mm256_storeu_pd(dst.add(8), _mm256_permute2f128_pd::<0x31>(q, r));
}

#[cfg(all(test, target_arch = "x86_64", target_feature = "avx2"))]
mod tests {
    use super::*;

    /// The loads put entry `k` of record `i` in lane `i` of register `k`, and the stores
    /// undo it.
    #[test]
    fn the_transposes_move_each_entry_to_its_lane_and_back() {
        let src: Vec<f64> = (0..12).map(|v| v as f64 + 0.5).collect();
        let mut lanes = [[0.0; 4]; 3];
        let mut back = [0.0; 12];
        // SAFETY: AVX2 is compiled in; `src` and `back` hold twelve doubles and each
        // `lanes[k]` four.
        unsafe {
            let e = load3x4(src.as_ptr());
            for k in 0..3 {
                _mm256_storeu_pd(lanes[k].as_mut_ptr(), e[k]);
            }
            store3x4(back.as_mut_ptr(), e);
        }
        for (k, lane) in lanes.iter().enumerate() {
            for (i, v) in lane.iter().enumerate() {
                assert_eq!(*v, src[3 * i + k]);
            }
        }
        assert_eq!(back.to_vec(), src);
    }
}
