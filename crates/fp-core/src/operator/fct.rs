//! Positivity-preserving flux correction shared by the `high_order` transport stages
//! ([`remap`](super::remap), [`drift_advection`](super::drift_advection)).
//!
//! **Method.** Zalesak's flux-corrected transport with the lower bound 0 only: a
//! conservative update is written as a non-negative low-order (donor-cell) update `p^L`
//! plus anti-diffusive face fluxes `A` (face `f` between cells `f-1` and `f`; `A > 0`
//! moves mass from `f-1` to `f`). Every cell `i` gets the ratio
//! `R_i = min(1, p^L_i / P_i)`, `P_i` the mass the anti-diffusive fluxes would take out of
//! it, and each face flux is scaled by the ratio of the cell it drains. Then every cell ends
//! `>= 0`, the fluxes still telescope (mass conserved to round-off), and where no cell
//! would go negative the high-order flux is used unchanged (no clipping of smooth peaks).
//!
//! Both stages apply it in one walk down the faces per group of lanes (a face is limited
//! as soon as both its cells' ratios are known, a cell updated as soon as both its faces
//! are); this module holds the pieces they share.
//!
//! Reference: S. T. Zalesak, J. Comput. Phys. 31 (1979) 335–362.

/// The ratio `R_i` of a cell holding `pl` after the donor-cell update, with anti-diffusive
/// fluxes `a0` through its lower face and `a1` through its upper face: 1 when they drain
/// at most `pl`, else the fraction of them that leaves it at 0. The quotient is formed
/// either way (and dropped where unused), so that loops over lanes vectorize with a
/// select rather than a branch per lane.
#[inline(always)]
pub(crate) fn drain_ratio(pl: f64, a0: f64, a1: f64) -> f64 {
    let drain = a1.max(0.0) + (-a0).max(0.0);
    let q = pl.max(0.0) / drain;
    if drain > pl {
        q
    } else {
        1.0
    }
}

/// The face fluxes `a` of a group of lanes, each scaled by the ratio of the cell it
/// drains: `rm`, that of the cell below the face, where the flux is positive, else `r0`,
/// that of the cell above.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(crate) fn limit<const G: usize>(a: [f64; G], rm: [f64; G], r0: [f64; G]) -> [f64; G] {
    let mut out = [0.0; G];
    for k in 0..G {
        out[k] = a[k] * blend(a[k] > 0.0, rm[k], r0[k]);
    }
    out
}

/// The cells of a group of lanes from their donor values `v` and the limited fluxes
/// through their lower (`lo`) and upper (`hi`) faces: `max(v - (hi - lo), 0)` (clamped at
/// 0 against a last-ulp undershoot where a cell is emptied exactly).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(crate) fn settle<const G: usize>(v: [f64; G], lo: [f64; G], hi: [f64; G]) -> [f64; G] {
    let mut out = [0.0; G];
    for k in 0..G {
        out[k] = (v[k] - (hi[k] - lo[k])).max(0.0);
    }
    out
}

/// `a` if `take_a`, else `b`, by a bit mask (a blend), with both values at hand: written
/// as a choice of which value to load, or even of values, lane loops compiled to masked
/// or per-lane scalar loads.
#[inline(always)]
pub(crate) fn blend(take_a: bool, a: f64, b: f64) -> f64 {
    let m = 0u64.wrapping_sub(u64::from(take_a));
    f64::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}
