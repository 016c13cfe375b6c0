//! Flux limiters for the TVD advection (Sweby 1984).
//!
//! With `r` the ratio of the upwind-side difference to the local difference
//! `p_{j+1} - p_j`, the limited flux is `F = F_upwind + phi(r) F_LW-correction`.
//!
//! | limiter | `phi(r)` |
//! |---|---|
//! | van Leer | `(r + |r|) / (1 + |r|)` |
//! | minmod | `max(0, min(1, r))` |
//! | superbee | `max(0, min(2r, 1), min(r, 2))` |
//! | MC | `max(0, min(2r, (1 + r)/2, 2))` |
//! | upwind | `0` (first-order upwind; linear in `p`) |
//!
//! The first four lie in Sweby's second-order TVD region and have `phi(1) = 1`; `upwind`
//! is the linear first-order scheme whose generator [`crate::spectral`] assembles. The kernels
//! never form `r` itself: they evaluate `phi(r) * delta` from the two differences, which
//! is free of the `0/0` of a flat region (van Leer: `2 a b / (a + b)` if `a b > 0`, else 0).
//!
//! References: P. K. Sweby, SIAM J. Numer. Anal. 21 (1984) 995–1011; B. van Leer,
//! J. Comput. Phys. 32 (1979) 101–136.

/// Which limiter the advection stages use. The paper uses van Leer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Limiter {
    #[default]
    VanLeer,
    Minmod,
    Superbee,
    Mc,
    Upwind,
}

impl Limiter {
    /// `phi(r)` itself. `max`/`min` chains rather than `clamp`: a NaN ratio gives 0
    /// (first-order upwind), never NaN.
    #[allow(clippy::manual_clamp)]
    pub fn phi(self, r: f64) -> f64 {
        match self {
            Limiter::VanLeer => (r + r.abs()) / (1.0 + r.abs()),
            Limiter::Minmod => r.min(1.0).max(0.0),
            Limiter::Superbee => (2.0 * r).min(1.0).max(r.min(2.0)).max(0.0),
            Limiter::Mc => (2.0 * r).min(0.5 * (1.0 + r)).min(2.0).max(0.0),
            Limiter::Upwind => 0.0,
        }
    }

    /// `phi(up / delta) * delta`, evaluated without dividing by `delta`.
    #[inline(always)]
    pub fn limited(self, up: f64, delta: f64) -> f64 {
        match self {
            Limiter::VanLeer => {
                let prod = up * delta;
                let s = up + delta;
                if prod > 0.0 {
                    2.0 * prod / s
                } else {
                    0.0
                }
            }
            Limiter::Minmod => {
                if up * delta > 0.0 {
                    if up.abs() < delta.abs() {
                        up
                    } else {
                        delta
                    }
                } else {
                    0.0
                }
            }
            Limiter::Upwind => 0.0,
            Limiter::Superbee | Limiter::Mc => {
                if delta == 0.0 {
                    0.0
                } else {
                    self.phi(up / delta) * delta
                }
            }
        }
    }
}
