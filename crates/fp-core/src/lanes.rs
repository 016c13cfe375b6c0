//! Small records of doubles moved between memory, where they lie one after another, and
//! AVX registers holding one entry of four records each: transposes in registers, a
//! few vector loads or stores instead of a scalar one per entry. Records of three
//! doubles (a `VelDiffusion`, a Cholesky factor `[f64; 3]`), of four (a state) and of
//! two (a maximum and its time). Moves only, so the values keep their bits.

#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
use std::arch::x86_64::*;

/// The `G` values of `v` from `at` on, as the array a walk down the faces keeps in
/// registers (the transport kernels' lane groups).
#[inline(always)]
pub(crate) fn group<const G: usize>(v: &[f64], at: usize) -> [f64; G] {
    <[f64; G]>::try_from(&v[at..at + G]).expect("a group of lanes")
}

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

/// The 4 x 4 transpose of four registers: `out[k]` lane `i` is `rows[i]` lane `k`. Its
/// own inverse.
///
/// # Safety
/// AVX must be available (it is compiled in).
#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
#[inline(always)]
pub(crate) unsafe fn transpose4(rows: [__m256d; 4]) -> [__m256d; 4] {
    let [r0, r1, r2, r3] = rows;
    // t0 = (r00 r10 r02 r12), t1 = (r01 r11 r03 r13), t2, t3 the same of r2, r3.
    let t0 = _mm256_unpacklo_pd(r0, r1);
    let t1 = _mm256_unpackhi_pd(r0, r1);
    let t2 = _mm256_unpacklo_pd(r2, r3);
    let t3 = _mm256_unpackhi_pd(r2, r3);
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

/// Four records of four doubles at `src` (sixteen consecutive doubles, a state
/// `[f64; 4]` each) as four registers, entry `k` of record `i` in lane `i` of register
/// `k`.
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `src` must point to sixteen readable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn load4x4(src: *const f64) -> [__m256d; 4] {
    transpose4([
        _mm256_loadu_pd(src),
        _mm256_loadu_pd(src.add(4)),
        _mm256_loadu_pd(src.add(8)),
        _mm256_loadu_pd(src.add(12)),
    ])
}

/// The inverse of [`load4x4`].
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `dst` must point to sixteen writable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn store4x4(dst: *mut f64, entries: [__m256d; 4]) {
    let rows = transpose4(entries);
    for (k, r) in rows.into_iter().enumerate() {
        _mm256_storeu_pd(dst.add(4 * k), r);
    }
}

/// Four records of two doubles at `src` (`a0 a1 b0 b1 c0 c1 d0 d1`) as
/// `(a0 b0 c0 d0), (a1 b1 c1 d1)`.
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `src` must point to eight readable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn load2x4(src: *const f64) -> [__m256d; 2] {
    let (v, w) = (_mm256_loadu_pd(src), _mm256_loadu_pd(src.add(4)));
    // Within 128-bit halves: (a0 c0 b0 d0) and (a1 c1 b1 d1); the middle lanes swap.
    [
        _mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_unpacklo_pd(v, w)),
        _mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_unpackhi_pd(v, w)),
    ]
}

/// The inverse of [`load2x4`].
///
/// # Safety
/// AVX2 must be available (it is compiled in) and `dst` must point to eight writable
/// consecutive doubles.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(crate) unsafe fn store2x4(dst: *mut f64, [e0, e1]: [__m256d; 2]) {
    // The lane swap is its own inverse: back to (a0 c0 b0 d0), (a1 c1 b1 d1).
    let (p, q) = (
        _mm256_permute4x64_pd::<0b11_01_10_00>(e0),
        _mm256_permute4x64_pd::<0b11_01_10_00>(e1),
    );
    _mm256_storeu_pd(dst, _mm256_unpacklo_pd(p, q));
    _mm256_storeu_pd(dst.add(4), _mm256_unpackhi_pd(p, q));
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

    /// The same for records of four and of two doubles.
    #[test]
    fn four_and_two_entry_records_move_to_their_lanes_and_back() {
        let src: Vec<f64> = (0..16).map(|v| v as f64 + 0.25).collect();
        let (mut l4, mut l2) = ([[0.0; 4]; 4], [[0.0; 4]; 2]);
        let (mut b4, mut b2) = ([0.0; 16], [0.0; 8]);
        // SAFETY: AVX2 is compiled in; `src` holds sixteen doubles, `b4` sixteen, `b2`
        // eight, and each lane array four.
        unsafe {
            let e = load4x4(src.as_ptr());
            for k in 0..4 {
                _mm256_storeu_pd(l4[k].as_mut_ptr(), e[k]);
            }
            store4x4(b4.as_mut_ptr(), e);
            let e = load2x4(src.as_ptr());
            for k in 0..2 {
                _mm256_storeu_pd(l2[k].as_mut_ptr(), e[k]);
            }
            store2x4(b2.as_mut_ptr(), e);
        }
        for i in 0..4 {
            for k in 0..4 {
                assert_eq!(l4[k][i], src[4 * i + k]);
            }
            for k in 0..2 {
                assert_eq!(l2[k][i], src[2 * i + k]);
            }
        }
        assert_eq!(b4.to_vec(), src);
        assert_eq!(b2.to_vec(), src[..8].to_vec());
    }
}
