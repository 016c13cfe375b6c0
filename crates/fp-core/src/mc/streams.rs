//! The random streams of the ensemble: path `i` draws from ChaCha8 stream `i` of the
//! seed (counter-based: no state shared between paths, so the ensemble does not depend
//! on the thread count), standard normals by the ziggurat method.

use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// The generator of path `path` under `seed`.
pub(super) fn path_rng(seed: u64, path: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(path as u64);
    rng
}

/// Standard normal pair: two draws of the 256-layer ziggurat (G. Marsaglia, W. W. Tsang,
/// J. Stat. Softw. 5 (2000) 8, as implemented by `rand_distr::StandardNormal`: one 64-bit
/// word per draw, 8 bits for the layer and 52 for the abscissa; about 1 % of draws take
/// the wedge or tail branch).
#[inline]
pub(super) fn normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    let a: f64 = StandardNormal.sample(rng);
    let b: f64 = StandardNormal.sample(rng);
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::{normal_pair, path_rng};

    /// The draws have the standard normal's moments and tails: 10^6 draws, each check
    /// within about four standard errors (mean 1e-3, variance 1.4e-3, fourth moment
    /// 1e-2; the two-sided 3-sigma tail 0.0027 with standard error 5e-5).
    #[test]
    fn normal_draws_have_gaussian_moments_and_tails() {
        let mut rng = path_rng(7, 3);
        let n = 1_000_000;
        let (mut s1, mut s2, mut s4, mut tail) = (0.0, 0.0, 0.0, 0usize);
        for _ in 0..n / 2 {
            let (a, b) = normal_pair(&mut rng);
            for z in [a, b] {
                s1 += z;
                s2 += z * z;
                s4 += z * z * z * z;
                tail += usize::from(z.abs() > 3.0);
            }
        }
        let nf = n as f64;
        let (m, v, k) = (s1 / nf, s2 / nf, s4 / nf);
        let p3 = tail as f64 / nf;
        assert!(m.abs() < 4e-3, "mean {m}");
        assert!((v - 1.0).abs() < 6e-3, "variance {v}");
        assert!((k - 3.0).abs() < 4e-2, "fourth moment {k}");
        assert!((p3 - 0.002_699_8).abs() < 2e-4, "P(|z| > 3) = {p3}");
    }

    /// Streams of different paths differ; one path's stream repeats.
    #[test]
    fn streams_are_per_path_and_repeatable() {
        let a = normal_pair(&mut path_rng(1, 0));
        let b = normal_pair(&mut path_rng(1, 1));
        assert_ne!(a, b);
        assert_eq!(a, normal_pair(&mut path_rng(1, 0)));
    }
}
