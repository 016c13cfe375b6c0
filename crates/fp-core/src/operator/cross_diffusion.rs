//! Explicit cross diffusion `D34` in the velocity plane (stage 5).
//!
//! **Equation.** `p_t = 2 d^2 (D34 p) / (d omega_h d omega_k)`.
//!
//! **Discretization.** The paper's central mixed difference applied to `q = D34 p`:
//!
//! ```text
//! p_{i,j} += dt 2 [ q_{i+1,j+1} - q_{i+1,j-1} - q_{i-1,j+1} + q_{i-1,j-1} ] / (4 dwh dwk)
//! ```
//!
//! with `q = 0` beyond the velocity walls.
//!
//! **Stability.** The stage is sub-cycled into `n = ceil(2 max|D34| dt / (dwh dwk))` steps
//! so the total stencil weight per sub-step, `2 |D34| dt_sub / (dwh dwk)`, is at most 1.
//! The mixed difference is not monotone: on its own it can create small negative values,
//! and at the walls the truncated stencil moves mass in or out. Both are measured by the
//! solver (minimum density, mass before renormalization) and reported, never hidden.
//!
//! **Order.** Second order in the cell sizes, first order in time.
//!
//! Reference: the paper's stage equation; for the positivity issue of the mixed
//! derivative see J. Douglas, J. E. Gunn, Numer. Math. 6 (1964) 428–453 and the
//! discussion in W. Hundsdorfer, J. Verwer, *Numerical Solution of Time-Dependent
//! Advection–Diffusion–Reaction Equations*, Springer 2003, §III.

/// Number of explicit sub-steps for the largest `|D34|` of a plane.
#[inline]
pub fn cross_substeps(max_abs_d34: f64, dt: f64, dwh: f64, dwk: f64) -> usize {
    ((2.0 * max_abs_d34 * dt / (dwh * dwk)).ceil() as usize).max(1)
}

/// Apply the explicit cross-diffusion stage of length `dt` to one `(nwh x nwk)` plane
/// (`omega_k` contiguous), with `D34` at the cell centres. Returns the sub-step count
/// (0 when `D34` vanishes on the plane).
///
/// # Panics
/// If the slices do not have `nwh * nwk` entries.
#[track_caller]
pub fn cross_diffusion_explicit(
    p: &mut [f64],
    nwh: usize,
    nwk: usize,
    d34: &[f64],
    dwh: f64,
    dwk: f64,
    dt: f64,
    q: &mut Vec<f64>,
) -> usize {
    assert_eq!(p.len(), nwh * nwk);
    assert_eq!(d34.len(), nwh * nwk);
    let dmax = d34.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if dmax == 0.0 || nwh < 2 || nwk < 2 || dt == 0.0 {
        return 0;
    }
    let ns = cross_substeps(dmax, dt, dwh, dwk);
    let k = 2.0 * (dt / ns as f64) / (4.0 * dwh * dwk);
    // q with a ring of zeros: (nwh + 2) x (nwk + 2).
    let w = nwk + 2;
    q.clear();
    q.resize((nwh + 2) * w, 0.0);
    for _ in 0..ns {
        for i in 0..nwh {
            let row = &mut q[(i + 1) * w + 1..(i + 1) * w + 1 + nwk];
            let pr = &p[i * nwk..(i + 1) * nwk];
            let dr = &d34[i * nwk..(i + 1) * nwk];
            for j in 0..nwk {
                row[j] = dr[j] * pr[j];
            }
        }
        for i in 0..nwh {
            let up = &q[(i + 2) * w..(i + 3) * w];
            let dn = &q[i * w..(i + 1) * w];
            let pr = &mut p[i * nwk..(i + 1) * nwk];
            for j in 0..nwk {
                pr[j] += k * (up[j + 2] - up[j] - dn[j + 2] + dn[j]);
            }
        }
    }
    ns
}
