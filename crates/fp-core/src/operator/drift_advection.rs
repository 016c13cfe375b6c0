//! Third-order upwind-biased drift advection along a velocity axis, SSP-RK2, positive
//! (the drift half of stages 3 and 4 of the `high_order` scheme).
//!
//! **Equation.** `p_t + (b p)_w = 0` with the effective drift `b = a - d_w D` given at the
//! faces (it varies along the line), zero flux through both walls.
//!
//! **Discretization.** Method of lines: `dp_i/dt = -(F_{i+1/2} - F_{i-1/2}) / dw` with
//! `F = b p_face` and the face value of the kappa = 1/3 upwind-biased reconstruction
//! (van Leer's kappa scheme, third order for smooth `p`):
//!
//! ```text
//! p_face = p_up + 1/2 [ 2/3 (p_down - p_up) + 1/3 (upwind difference) ]
//! ```
//!
//! (`p_up`, `p_down` the cells upwind and downwind of the face; beside a wall the missing
//! upwind neighbour is taken equal to the wall cell). Time: Heun's method in Shu–Osher
//! form (SSP-RK2), `p1 = E(p)`, `p2 = E(p1)`, `p <- (p + p2) / 2`, second order.
//!
//! **Positivity and conservation.** Each Euler stage `E` is the donor-cell (upwind) update
//! plus anti-diffusive fluxes limited as in [`remap`](super::remap) (Zalesak FCT with the
//! lower bound 0): the donor update is non-negative when every cell's outflow Courant
//! number `dt/dw (max(b_{i+1/2}, 0) + max(-b_{i-1/2}, 0))` is at most 1, so every stage,
//! and the convex SSP combination, is non-negative. The stage is sub-cycled to keep that
//! number below `0.8`. Fluxes telescope and the walls carry none: mass is conserved to
//! round-off. Non-negativity with conservation bounds the L1 norm, so the scheme is
//! stable; the limiter is inactive wherever the density is well above zero, so smooth
//! peaks are not clipped.
//!
//! References: B. van Leer, J. Comput. Phys. 32 (1979) 101–136 (kappa schemes);
//! C.-W. Shu, S. Osher, J. Comput. Phys. 77 (1988) 439–471 (SSP Runge–Kutta);
//! S. T. Zalesak, J. Comput. Phys. 31 (1979) 335–362.

/// Order in the cell size this operator is built for: the kappa = 1/3 reconstruction is
/// third order in space, SSP-RK2 second order in time, where the positivity limiter is
/// inactive.
pub const SPACE_ORDER: f64 = 3.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 2.0;

/// Largest outflow Courant number of a sub-step.
pub const DRIFT_CFL: f64 = 0.8;

/// Scratch buffers of the drift-advection kernel.
#[derive(Debug, Default, Clone)]
pub struct DriftWork {
    p0: Vec<f64>,
    q: Vec<f64>,
    gl: Vec<f64>,
    ga: Vec<f64>,
    ratio: Vec<f64>,
}

/// Number of sub-steps the stage takes for `dt` on an `(n x nb)` block with face drifts
/// `b` (`(n + 1) * nb`, wall rows ignored).
pub fn drift_substeps(b: &[f64], n: usize, nb: usize, dw: f64, dt: f64) -> usize {
    // Outflow of cell i: max(b_{i+1}, 0) (not at the upper wall) + max(-b_i, 0) (not at
    // the lower wall); taken row by row so the loop vectorizes.
    let mut cmax: f64 = 0.0;
    for i in 0..n {
        let (lo, hi) = (&b[i * nb..(i + 1) * nb], &b[(i + 1) * nb..(i + 2) * nb]);
        // Wall rows are never read (they may hold anything).
        let m = if i == 0 {
            hi.iter().fold(0.0f64, |m, &h| m.max(h))
        } else if i + 1 == n {
            lo.iter().fold(0.0f64, |m, &l| m.max(-l))
        } else {
            lo.iter()
                .zip(hi)
                .fold(0.0f64, |m, (&l, &h)| m.max(h.max(0.0) + (-l).max(0.0)))
        };
        cmax = cmax.max(m);
    }
    ((cmax * dt / dw / DRIFT_CFL).ceil() as usize).max(1)
}

/// Advect an `(n x nb)` block along its outer axis for `dt` with face drifts `b`
/// (`b[f * nb + l]`, faces `0..=n`, the wall faces `0` and `n` ignored). Returns the
/// number of sub-steps.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn advect_drift(
    p: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    dw: f64,
    dt: f64,
    work: &mut DriftWork,
) -> usize {
    assert_eq!(p.len(), n * nb, "drift advection: block length");
    assert!(b.len() >= (n + 1) * nb, "drift advection: face drifts");
    if n < 2 || dt == 0.0 {
        return 0;
    }
    let ns = drift_substeps(b, n, nb, dw, dt);
    let lam = dt / ns as f64 / dw;
    work.p0.resize(n * nb, 0.0);
    work.q.resize(n * nb, 0.0);
    for _ in 0..ns {
        work.p0.copy_from_slice(p);
        // p1 = E(p0) in p; p2 = E(p1) in q; p = (p0 + p2) / 2.
        let DriftWork {
            p0,
            q,
            gl,
            ga,
            ratio,
        } = work;
        euler_stage(p0, p, n, nb, b, lam, gl, ga, ratio);
        euler_stage(p, q, n, nb, b, lam, gl, ga, ratio);
        for ((x, &a), &c) in p.iter_mut().zip(p0.iter()).zip(q.iter()) {
            *x = 0.5 * (a + c);
        }
    }
    ns
}

/// One limited forward-Euler stage: `out = E(p)`.
#[allow(clippy::too_many_arguments)]
fn euler_stage(
    p: &[f64],
    out: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    lam: f64,
    gl: &mut Vec<f64>,
    ga: &mut Vec<f64>,
    ratio: &mut Vec<f64>,
) {
    let nf = n + 1;
    // Every interior face is written below; the wall faces carry no flux.
    gl.resize(nf * nb, 0.0);
    ga.resize(nf * nb, 0.0);
    for v in [&mut *gl, &mut *ga] {
        v[..nb].fill(0.0);
        v[n * nb..].fill(0.0);
    }
    const A3: f64 = 2.0 / 3.0;
    const B3: f64 = 1.0 / 3.0;
    for f in 1..n {
        let bf = &b[f * nb..(f + 1) * nb];
        let pm1 = &p[(f - 1) * nb..f * nb];
        let p0 = &p[f * nb..(f + 1) * nb];
        let pm2 = if f >= 2 {
            &p[(f - 2) * nb..(f - 1) * nb]
        } else {
            pm1
        };
        let pp1 = if f + 1 < n {
            &p[(f + 1) * nb..(f + 2) * nb]
        } else {
            p0
        };
        let (g, a) = (&mut gl[f * nb..(f + 1) * nb], &mut ga[f * nb..(f + 1) * nb]);
        for l in 0..nb {
            let c = lam * bf[l];
            let (donor, up) = if c > 0.0 {
                (pm1[l], pm1[l] - pm2[l])
            } else {
                (p0[l], pp1[l] - p0[l])
            };
            g[l] = c * donor;
            a[l] = 0.5 * c.abs() * (A3 * (p0[l] - pm1[l]) + B3 * up);
        }
    }
    // Donor-cell update into `out`, then the positivity-limited anti-diffusive fluxes
    // (wall faces carry none: their rows of `ga` are zero).
    for i in 0..n {
        let (g0, g1) = (&gl[i * nb..(i + 1) * nb], &gl[(i + 1) * nb..(i + 2) * nb]);
        let (x, y) = (&p[i * nb..(i + 1) * nb], &mut out[i * nb..(i + 1) * nb]);
        for l in 0..nb {
            y[l] = x[l] - (g1[l] - g0[l]);
        }
    }
    super::fct::limit_and_apply(out, ga, n, nb, false, ratio);
}
