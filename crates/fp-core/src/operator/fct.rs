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
//! Reference: S. T. Zalesak, J. Comput. Phys. 31 (1979) 335–362.

/// Limit the anti-diffusive fluxes `ga` (`(n + 1) x nb`, faces outer, lanes inner) against
/// the donor-cell values `p` (`n x nb`, non-negative) and apply them: on return `ga` holds
/// the limited fluxes and `p_i -= ga_{i+1} - ga_i` (clamped at 0 against a last-ulp
/// undershoot where a cell is emptied exactly). With `periodic`, faces `0` and `n` are the
/// same face and the cells beyond the ends are the wrapped ones; otherwise the cells
/// beyond the ends drain nothing (their ratio is 0), so fluxes that would take mass from
/// outside are cancelled.
pub fn limit_and_apply(
    p: &mut [f64],
    ga: &mut [f64],
    n: usize,
    nb: usize,
    periodic: bool,
    ratio: &mut Vec<f64>,
) {
    debug_assert_eq!(p.len(), n * nb);
    debug_assert!(ga.len() >= (n + 1) * nb);
    // ratio row r holds cell r - 1 (ghost rows: wrapped or 0).
    ratio.resize((n + 2) * nb, 0.0);
    for i in 0..n {
        let (a0, a1) = (&ga[i * nb..(i + 1) * nb], &ga[(i + 1) * nb..(i + 2) * nb]);
        let pi = &p[i * nb..(i + 1) * nb];
        let r = &mut ratio[(i + 1) * nb..(i + 2) * nb];
        for l in 0..nb {
            r[l] = drain_ratio(pi[l], a0[l], a1[l]);
        }
    }
    if periodic {
        ratio.copy_within(n * nb..(n + 1) * nb, 0);
        ratio.copy_within(nb..2 * nb, (n + 1) * nb);
    } else {
        ratio[..nb].fill(0.0);
        ratio[(n + 1) * nb..(n + 2) * nb].fill(0.0);
    }
    for f in 0..=n {
        limit_face_then_cell(p, ga, ratio, nb, f);
    }
}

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

/// Face `f` of the limiting (rows of `ga` are faces, row `f` of `ratio` holds cell
/// `f - 1`): its fluxes scaled by the ratio of the cell each drains (`f - 1` where the
/// flux is positive, else `f`); then cell `f - 1`, both of whose faces are final,
/// updated, `p = max(p - (A_f - A_{f-1}), 0)` (clamped at 0 against a last-ulp
/// undershoot).
#[inline(always)]
fn limit_face_then_cell(p: &mut [f64], ga: &mut [f64], ratio: &[f64], nb: usize, f: usize) {
    let (lower, upper) = ga.split_at_mut(f * nb);
    let a = &mut upper[..nb];
    let (rm, r0) = ratio[f * nb..(f + 2) * nb].split_at(nb);
    for ((a, &m), &z) in a.iter_mut().zip(rm).zip(r0) {
        *a *= pick_ratio(*a, m, z);
    }
    if f == 0 {
        return;
    }
    let (a0, a1) = (&lower[(f - 1) * nb..][..nb], &*a);
    let x = &mut p[(f - 1) * nb..f * nb];
    for ((x, &a0), &a1) in x.iter_mut().zip(a0).zip(a1) {
        *x = (*x - (a1 - a0)).max(0.0);
    }
}

/// The ratio a face flux `a` is scaled by: `rm`, that of the cell below the face, where
/// the flux drains it (`a > 0`), else `r0`, that of the cell above. Both are at hand and
/// one is picked by a bit mask (a blend): written as a choice of which one to load, the
/// loops compiled to per-lane scalar loads.
#[inline(always)]
pub(crate) fn pick_ratio(a: f64, rm: f64, r0: f64) -> f64 {
    let take_m = 0u64.wrapping_sub(u64::from(a > 0.0));
    f64::from_bits((rm.to_bits() & take_m) | (r0.to_bits() & !take_m))
}
