//! The random streams of the ensemble: path `i` draws from ChaCha8 stream `i` of the
//! seed (counter-based: no state shared between paths, so the ensemble does not depend
//! on the thread count), standard normals by the ziggurat method.
//!
//! A group step draws its pairs with [`normal_pairs`]: about 99 % of the sampler's
//! draws are accepted by the ziggurat's first comparison, which needs one 64-bit word
//! and one table entry. `normal_pairs` reads each path's two words and makes that test
//! itself, and hands a pair it does not settle (about 3 %) to the sampler, with the two
//! words handed out again first ([`Replay`]), so the draws are bitwise the sampler's.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use std::sync::OnceLock;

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
pub(super) fn normal_pair<R: RngCore>(rng: &mut R) -> (f64, f64) {
    let a: f64 = StandardNormal.sample(rng);
    let b: f64 = StandardNormal.sample(rng);
    (a, b)
}

/// The layer abscissae `x_0 > x_1 > ... > x_255 > x_256 = 0` of `StandardNormal`'s
/// ziggurat, read off the sampler itself (so the first test below is the sampler's, for
/// whatever table it has), or `None` when the sampler does not behave as that test
/// assumes on a check of words (the pairs then all come from the sampler).
fn layers() -> Option<&'static [f64; 257]> {
    static LAYERS: OnceLock<Option<[f64; 257]>> = OnceLock::new();
    LAYERS
        .get_or_init(|| {
            let mut x = [0.0; 257];
            // u = 2^-51, the abscissa bits of 3 + 2^-51 in [2, 4): `u x_i` is exact, and
            // below `x_{i+1}` for every layer but the last, which the wedge accepts with
            // the next word's uniform 1/2 (`exp(-(u x)^2 / 2)` is 1 there).
            let bits = (3.0f64 + 2.0 * f64::EPSILON).to_bits() & ((1 << 52) - 1);
            for (i, xi) in x.iter_mut().take(256).enumerate() {
                let mut words = Words::new([i as u64 | (bits << 12), 1 << 63]);
                let z: f64 = StandardNormal.sample(&mut words);
                let expect = if i < 255 { 1 } else { 2 };
                if words.read != expect || !z.is_finite() || z <= 0.0 {
                    return None;
                }
                *xi = z * 2f64.powi(51);
            }
            // The check: words of every layer with abscissae across [-1, 1), where the
            // first test decides, give the sampler's own draw.
            let mut w = 0x9e37_79b9_7f4a_7c15u64;
            for _ in 0..4096 {
                w = w
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                if let Some(z) = first_test(&x, w) {
                    let mut words = Words::new([w, 0]);
                    let s: f64 = StandardNormal.sample(&mut words);
                    if s.to_bits() != z.to_bits() || words.read != 1 {
                        return None;
                    }
                }
            }
            Some(x)
        })
        .as_ref()
}

/// The ziggurat's first test on `w`: layer `i = w & 0xff`, `u` in `[-1, 1)` from the top
/// 52 bits, accepted when `|u x_i| < x_{i+1}`, which is then the draw.
#[inline(always)]
fn first_test(x: &[f64; 257], w: u64) -> Option<f64> {
    let i = (w & 0xff) as usize;
    let u = f64::from_bits((w >> 12) | (1024 << 52)) - 3.0;
    let z = u * x[i];
    (z.abs() < x[i + 1]).then_some(z)
}

/// A generator that hands out fixed words and counts them (to read the sampler's
/// table); past its two words it gives zeros.
struct Words {
    words: [u64; 2],
    read: usize,
}

impl Words {
    fn new(words: [u64; 2]) -> Self {
        Words { words, read: 0 }
    }
}

impl RngCore for Words {
    fn next_u32(&mut self) -> u32 {
        self.next_u64() as u32
    }
    fn next_u64(&mut self) -> u64 {
        self.read += 1;
        self.words.get(self.read - 1).copied().unwrap_or(0)
    }
    fn fill_bytes(&mut self, dst: &mut [u8]) {
        for chunk in dst.chunks_mut(8) {
            let w = self.next_u64().to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
    }
}

/// The two 64-bit words a group step read ahead for one path, handed out again (as
/// their four 32-bit halves, low half first) before the path's own generator goes on.
/// The generator's 64-bit reads are two consecutive 32-bit ones, so a sampler run on
/// this draws exactly what it would have drawn from the generator before the words were
/// read.
struct Replay<'a> {
    words: [u32; 4],
    next: usize,
    rng: &'a mut ChaCha8Rng,
}

impl<'a> Replay<'a> {
    fn new(w0: u64, w1: u64, rng: &'a mut ChaCha8Rng) -> Self {
        let words = [w0 as u32, (w0 >> 32) as u32, w1 as u32, (w1 >> 32) as u32];
        Replay {
            words,
            next: 0,
            rng,
        }
    }
}

impl RngCore for Replay<'_> {
    fn next_u32(&mut self) -> u32 {
        match self.words.get(self.next) {
            Some(&w) => {
                self.next += 1;
                w
            }
            None => self.rng.next_u32(),
        }
    }

    fn next_u64(&mut self) -> u64 {
        if self.next == self.words.len() {
            return self.rng.next_u64();
        }
        let lo = self.next_u32();
        u64::from(lo) | (u64::from(self.next_u32()) << 32)
    }

    /// Whole words, little-endian; the unused bytes of a last partial word are dropped
    /// (as the generator's own byte fill does).
    fn fill_bytes(&mut self, dst: &mut [u8]) {
        for chunk in dst.chunks_mut(4) {
            let w = self.next_u32().to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
    }
}

/// One [`normal_pair`] for every path `i` of the group with `alive[i]`, handed to
/// `out(i, a, b)` in index order: bitwise the pairs [`normal_pair`] draws, each path's
/// stream left where [`normal_pair`] leaves it. Each path's two words are read, and a
/// pair whose words both pass the ziggurat's first test is taken from them; the others
/// come from the sampler on a [`Replay`] of the words.
pub(super) fn normal_pairs(
    rngs: &mut [ChaCha8Rng],
    alive: &[bool],
    mut out: impl FnMut(usize, f64, f64),
) {
    let live = rngs.iter_mut().enumerate().filter(|(i, _)| alive[*i]);
    let Some(x) = layers() else {
        for (i, rng) in live {
            let (a, b) = normal_pair(rng);
            out(i, a, b);
        }
        return;
    };
    for (i, rng) in live {
        let (w0, w1) = (rng.next_u64(), rng.next_u64());
        let (a, b) = match first_test(x, w0).zip(first_test(x, w1)) {
            Some(pair) => pair,
            None => normal_pair(&mut Replay::new(w0, w1, rng)),
        };
        out(i, a, b);
    }
}

#[cfg(test)]
mod tests {
    use super::{first_test, layers, normal_pair, normal_pairs, path_rng, Replay};
    use rand_chacha::ChaCha8Rng;
    use rand_core::RngCore;

    /// A replay of a generator's next two 64-bit words, then the generator, reads as
    /// the generator itself: 32- and 64-bit reads and bytes mixed, so that reads
    /// straddle the replayed words and the generator's block boundaries.
    #[test]
    fn replay_reads_as_the_generator() {
        for (seed, path, lead) in [
            (0, 0, 0),
            (1, 7, 1),
            (42, 1 << 33, 3),
            (u64::MAX, 12_345, 2),
        ] {
            let mut rng = path_rng(seed, path);
            let mut theirs = path_rng(seed, path);
            let (w0, w1) = (rng.next_u64(), rng.next_u64());
            let mut ours = Replay::new(w0, w1, &mut rng);
            for k in 0..700 {
                match (k + lead) % 7 {
                    0 | 3 => assert_eq!(ours.next_u32(), theirs.next_u32(), "{seed} {path} {k}"),
                    5 => {
                        let (mut a, mut b) = ([0u8; 11], [0u8; 11]);
                        ours.fill_bytes(&mut a);
                        theirs.fill_bytes(&mut b);
                        assert_eq!(a, b, "{seed} {path} {k}");
                    }
                    _ => assert_eq!(ours.next_u64(), theirs.next_u64(), "{seed} {path} {k}"),
                }
            }
        }
    }

    /// The group draw is the one-path draw, pair by pair, for live paths (dead ones keep
    /// their streams), over enough steps that about 3 % of the pairs (some thousands)
    /// need the sampler, and the streams end in the same place.
    #[test]
    fn group_pairs_are_the_samplers_pairs() {
        let n = 37;
        let mut ours: Vec<ChaCha8Rng> = (0..n).map(|p| path_rng(9, p)).collect();
        let mut theirs: Vec<ChaCha8Rng> = (0..n).map(|p| path_rng(9, p)).collect();
        let x = layers().expect("the sampler's table could be read");
        let mut slow = 0usize;
        for step in 0..3000 {
            let alive: Vec<bool> = (0..n).map(|p| (p + step) % 5 != 0 && p != 4).collect();
            let mut got = vec![None; n];
            normal_pairs(&mut ours, &alive, |i, a, b| got[i] = Some((a, b)));
            for p in 0..n {
                if alive[p] {
                    // Whether this pair's words settle it (read off a copy).
                    let mut peek = theirs[p].clone();
                    let words = [peek.next_u64(), peek.next_u64()];
                    slow += usize::from(!words.iter().all(|&w| first_test(x, w).is_some()));
                    let want = normal_pair(&mut theirs[p]);
                    let (a, b) = got[p].expect("a live path gets a pair");
                    assert_eq!(
                        (a.to_bits(), b.to_bits()),
                        (want.0.to_bits(), want.1.to_bits())
                    );
                } else {
                    assert!(got[p].is_none());
                }
            }
        }
        // About 3 % of the pairs took the sampler's branch.
        assert!(slow > 1000, "{slow} pairs not settled by the first test");
        for p in 0..n {
            assert_eq!(
                ours[p].next_u64(),
                theirs[p].next_u64(),
                "path {p} after the run"
            );
        }
    }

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
