//! The random streams of the ensemble: path `i` draws from ChaCha8 stream `i` of the
//! seed (counter-based: no state shared between paths, so the ensemble does not depend
//! on the thread count), standard normals by Marsaglia's polar method.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// The generator of path `path` under `seed`.
pub(super) fn path_rng(seed: u64, path: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(path as u64);
    rng
}

/// Standard normal pair by Marsaglia's polar method (no trigonometry): `(u, v)`
/// uniform on the square `(-1, 1)^2` from 53-bit draws, rejected outside the unit disc,
/// then `(u, v) sqrt(-2 ln s / s)`, `s = u^2 + v^2` (G. Marsaglia, T. A. Bray, SIAM Rev.
/// 6 (1964) 260–264).
#[inline]
pub(super) fn normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    const S: f64 = 2.0 / (1u64 << 53) as f64;
    loop {
        let u = (rng.next_u64() >> 11) as f64 * S - 1.0;
        let v = (rng.next_u64() >> 11) as f64 * S - 1.0;
        let s = u * u + v * v;
        if s < 1.0 && s > 0.0 {
            let f = (-2.0 * s.ln() / s).sqrt();
            return (u * f, v * f);
        }
    }
}
