//! Exact-answer tests of each split operator (docs/method.md, "Exact answers"):
//! conservation, positivity, equilibrium, exactness of special cases. Seeded random inputs,
//! sizes swept.

use fp_core::operator::advection::{advect_periodic, advect_periodic_step, AdvectionWork};
use fp_core::operator::chang_cooper::{
    chang_cooper_implicit, chang_cooper_matrix, chang_cooper_solve, chang_cooper_solve_shared,
    chang_cooper_weights, lanes_share_weights, matrix_len, shared_matrix_len, shared_weights,
    ChangCooperWork,
};
use fp_core::operator::cross_diffusion::{cross_diffusion_explicit, cross_substeps};
use fp_core::operator::limiter::Limiter;
use fp_core::operator::thomas::solve_tridiagonal_batched;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const LIMITERS: [Limiter; 4] = [
    Limiter::VanLeer,
    Limiter::Minmod,
    Limiter::Superbee,
    Limiter::Mc,
];

fn sum(v: &[f64]) -> f64 {
    v.iter().sum()
}

#[test]
fn limiters_lie_in_sweby_region_and_pass_through_one() {
    for lim in LIMITERS {
        assert!(
            (lim.phi(1.0) - 1.0).abs() < 1e-15,
            "{lim:?}: phi(1) = {}",
            lim.phi(1.0)
        );
        for k in -400..=400 {
            let r = k as f64 * 0.025;
            let phi = lim.phi(r);
            if r <= 0.0 {
                assert_eq!(phi, 0.0, "{lim:?} at r = {r}");
            } else {
                assert!(
                    phi >= 0.0 && phi <= 2.0 * r + 1e-15 && phi <= 2.0 + 1e-15,
                    "{lim:?}: phi({r}) = {phi}"
                );
            }
            // limited(up, delta) == phi(up/delta) * delta
            let delta = 0.7;
            let lv = lim.limited(r * delta, delta);
            assert!(
                (lv - phi * delta).abs() < 1e-14,
                "{lim:?} r = {r}: {lv} vs {}",
                phi * delta
            );
        }
        assert_eq!(lim.limited(1.0, 0.0), 0.0);
        assert_eq!(lim.limited(0.0, 0.0), 0.0);
    }
}

#[test]
fn advection_conserves_mass_and_positivity() {
    let mut rng = StdRng::seed_from_u64(0);
    let mut work = AdvectionWork::default();
    for &(n, nb) in &[(8usize, 1usize), (33, 5), (64, 16)] {
        for lim in LIMITERS {
            for &c in &[0.3, -0.45, 0.8, -1.0, 2.7, -3.3] {
                let mut p: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
                // Include exact zeros and a spike.
                p[0] = 0.0;
                p[nb.min(n * nb - 1)] = 10.0;
                let m0 = sum(&p);
                let ns = advect_periodic(&mut p, n, nb, c, 0.8, lim, &mut work);
                assert_eq!(ns, (c.abs() / 0.8).ceil() as usize);
                let m1 = sum(&p);
                assert!(
                    (m1 - m0).abs() <= 1e-13 * m0,
                    "n={n} c={c} {lim:?}: mass {m0} -> {m1}"
                );
                assert!(
                    p.iter().all(|&v| v >= 0.0),
                    "n={n} c={c} {lim:?}: negative value"
                );
            }
        }
    }
}

#[test]
fn square_wave_once_around_creates_no_new_extrema() {
    let n = 100;
    let mut work = AdvectionWork::default();
    for lim in LIMITERS {
        for &c in &[0.8f64, -0.8, 0.37] {
            let mut p: Vec<f64> = (0..n)
                .map(|j| if (20..45).contains(&j) { 1.0 } else { 0.2 })
                .collect();
            let steps = (n as f64 / c.abs()).round() as usize;
            for _ in 0..steps {
                advect_periodic_step(&mut p, n, 1, c, lim, &mut work);
                let (mn, mx) = p
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                assert!(
                    mn >= 0.2 - 1e-14 && mx <= 1.0 + 1e-14,
                    "{lim:?} c={c}: range [{mn}, {mx}]"
                );
            }
            // Mass is that of the initial wave.
            let m: f64 = p.iter().sum();
            assert!(
                (m - (25.0 + 0.2 * 75.0)).abs() < 1e-11,
                "{lim:?} c={c}: mass {m}"
            );
        }
    }
}

#[test]
fn courant_one_is_the_exact_periodic_shift() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut work = AdvectionWork::default();
    let (n, nb) = (17, 3);
    for lim in LIMITERS {
        let p0: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
        for &(c, shift) in &[(1.0f64, 1i64), (-1.0, -1)] {
            let mut p = p0.clone();
            for _ in 0..5 {
                advect_periodic_step(&mut p, n, nb, c, lim, &mut work);
            }
            for j in 0..n {
                let src = (j as i64 - 5 * shift).rem_euclid(n as i64) as usize;
                for l in 0..nb {
                    assert_eq!(
                        p[j * nb + l],
                        p0[src * nb + l],
                        "{lim:?} c={c} cell {j} lane {l}"
                    );
                }
            }
        }
    }
}

#[test]
fn mass_wraps_across_plus_minus_pi() {
    // A bump in the last cells crosses the periodic seam intact at c = 1.
    let n = 12;
    let mut p = vec![0.0; n];
    p[n - 2] = 1.0;
    p[n - 1] = 2.0;
    let mut work = AdvectionWork::default();
    advect_periodic(&mut p, n, 1, 2.0, 1.0, Limiter::VanLeer, &mut work);
    assert_eq!(p[0], 1.0);
    assert_eq!(p[1], 2.0);
    assert_eq!(p[n - 1], 0.0);
}

/// Dense Gaussian elimination with partial pivoting: the slow, simple reference.
fn dense_solve(a: &mut [Vec<f64>], b: &mut [f64]) -> Vec<f64> {
    let n = b.len();
    for k in 0..n {
        let piv = (k..n)
            .max_by(|&i, &j| a[i][k].abs().partial_cmp(&a[j][k].abs()).unwrap())
            .unwrap();
        a.swap(k, piv);
        b.swap(k, piv);
        for i in k + 1..n {
            let f = a[i][k] / a[k][k];
            for j in k..n {
                a[i][j] -= f * a[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|j| a[i][j] * x[j]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    x
}

#[test]
fn thomas_matches_dense_solve() {
    let mut rng = StdRng::seed_from_u64(2);
    for &n in &[2usize, 5, 50, 200] {
        let nb = 3;
        let mut sub = vec![0.0f64; n * nb];
        let mut diag = vec![0.0; n * nb];
        let mut sup = vec![0.0f64; n * nb];
        let mut rhs = vec![0.0; n * nb];
        for i in 0..n * nb {
            sub[i] = rng.random_range(-1.0..1.0);
            sup[i] = rng.random_range(-1.0..1.0);
            diag[i] = sub[i].abs() + sup[i].abs() + rng.random_range(0.1..2.0);
            rhs[i] = rng.random_range(-1.0..1.0);
        }
        let orig = rhs.clone();
        let mut work = vec![0.0; n * nb];
        solve_tridiagonal_batched(&sub, &diag, &sup, &mut rhs, n, nb, &mut work);
        for l in 0..nb {
            let mut a = vec![vec![0.0; n]; n];
            let mut b = vec![0.0; n];
            for j in 0..n {
                a[j][j] = diag[j * nb + l];
                if j > 0 {
                    a[j][j - 1] = sub[j * nb + l];
                }
                if j + 1 < n {
                    a[j][j + 1] = sup[j * nb + l];
                }
                b[j] = orig[j * nb + l];
            }
            let x = dense_solve(&mut a.clone(), &mut b.clone());
            let tol = f64::EPSILON * 16.0 * n as f64;
            for j in 0..n {
                let xt = rhs[j * nb + l];
                assert!(
                    (xt - x[j]).abs() <= tol * (1.0 + x[j].abs()),
                    "n={n} lane {l} row {j}: {xt} vs {}",
                    x[j]
                );
            }
            // Residual of the Thomas solution itself.
            for j in 0..n {
                let mut r = a[j][j] * rhs[j * nb + l] - b[j];
                if j > 0 {
                    r += a[j][j - 1] * rhs[(j - 1) * nb + l];
                }
                if j + 1 < n {
                    r += a[j][j + 1] * rhs[(j + 1) * nb + l];
                }
                assert!(r.abs() <= tol * 4.0, "n={n} residual {r}");
            }
        }
    }
}

#[test]
fn chang_cooper_weights_are_safe_at_the_limits() {
    let dw = 0.1;
    for &(b, d) in &[
        (0.0, 1.0),
        (1e-300, 1.0),
        (-1e-300, 1.0),
        (1e-12, 1.0),
        (5.0, 1e-3),
        (-5.0, 1e-3),
        (1e3, 1e-9),
        (-1e3, 1e-9),
        (2.0, 0.0),
        (-2.0, 0.0),
        (1e8, 1.0),
        (0.0, 0.0),
    ] {
        let (a, bw) = chang_cooper_weights(b, d, dw);
        assert!(
            a.is_finite() && bw.is_finite() && a >= 0.0 && bw >= 0.0,
            "b={b} D={d}: A={a} B={bw}"
        );
        // A - B = b (flux of a uniform density is b p), to round-off.
        assert!(
            (a - bw - b).abs() <= 1e-12 * (1.0 + b.abs() + d / dw),
            "b={b} D={d}: A-B={} vs {b}",
            a - bw
        );
    }
    // w -> 0 gives central weights D/dw.
    let (a, b) = chang_cooper_weights(1e-14, 2.0, 0.5);
    assert!((a - 4.0).abs() < 1e-12 && (b - 4.0).abs() < 1e-12);
    // D = 0 is the upwind limit.
    assert_eq!(chang_cooper_weights(3.0, 0.0, 0.1), (3.0, 0.0));
    assert_eq!(chang_cooper_weights(-3.0, 0.0, 0.1), (0.0, 3.0));
}

fn ou_faces(n: usize, lo: f64, dw: f64, gamma: f64, d: f64, nb: usize) -> (Vec<f64>, Vec<f64>) {
    let mut b = vec![0.0; (n + 1) * nb];
    let dd = vec![d; (n + 1) * nb];
    for f in 0..=n {
        for l in 0..nb {
            b[f * nb + l] = -gamma * (lo + f as f64 * dw);
        }
    }
    (b, dd)
}

#[test]
fn chang_cooper_conserves_mass_and_positivity() {
    let mut rng = StdRng::seed_from_u64(3);
    let mut work = ChangCooperWork::default();
    for &(n, nb) in &[(3usize, 1usize), (40, 7), (128, 4)] {
        for &dt in &[1e-3, 0.1, 10.0] {
            let b: Vec<f64> = (0..(n + 1) * nb)
                .map(|_| rng.random_range(-50.0..50.0))
                .collect();
            let d: Vec<f64> = (0..(n + 1) * nb)
                .map(|i| match i % 4 {
                    0 => 0.0,
                    1 => 1e-12,
                    _ => rng.random_range(0.0..3.0),
                })
                .collect();
            let mut p: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
            let m0 = sum(&p);
            chang_cooper_implicit(&mut p, n, nb, &b, &d, 0.2, dt, &mut work);
            let m1 = sum(&p);
            assert!(
                (m1 - m0).abs() <= 1e-13 * m0,
                "n={n} dt={dt}: mass {m0} -> {m1}"
            );
            assert!(p.iter().all(|&v| v >= 0.0), "n={n} dt={dt}: negative");
        }
    }
}

#[test]
fn chang_cooper_keeps_discrete_maxwell_boltzmann_and_relaxes_to_it() {
    let (n, nb) = (64usize, 2usize);
    let (lo, hi) = (-6.0, 6.0);
    let dw = (hi - lo) / n as f64;
    let (gamma, d) = (1.3, 0.7);
    let (b, dd) = ou_faces(n, lo, dw, gamma, d, nb);
    // Discrete MB: p_{j+1}/p_j = A/B; for OU with constant D this is the exact Gaussian
    // exp(-gamma w^2 / (2D)) at the centres.
    let mut mb = vec![0.0; n * nb];
    for j in 0..n {
        let w = lo + (j as f64 + 0.5) * dw;
        for l in 0..nb {
            mb[j * nb + l] = (-gamma * w * w / (2.0 * d)).exp();
        }
    }
    for j in 0..n - 1 {
        let (a, bw) = chang_cooper_weights(b[(j + 1) * nb], d, dw);
        let ratio = mb[(j + 1) * nb] / mb[j * nb];
        assert!(
            (ratio - a / bw).abs() <= 1e-12 * ratio,
            "face {j}: {ratio} vs {}",
            a / bw
        );
    }
    let mut work = ChangCooperWork::default();
    let mut p = mb.clone();
    for _ in 0..1000 {
        chang_cooper_implicit(&mut p, n, nb, &b, &dd, dw, 0.05, &mut work);
    }
    for i in 0..n * nb {
        assert!(
            (p[i] - mb[i]).abs() <= 1e-12 * mb.iter().cloned().fold(0.0, f64::max),
            "cell {i}: {} vs {}",
            p[i],
            mb[i]
        );
    }
    // From a uniform start it relaxes to the same state (normalized).
    let mut q = vec![1.0; n * nb];
    let mq = sum(&q);
    for _ in 0..400 {
        chang_cooper_implicit(&mut q, n, nb, &b, &dd, dw, 0.5, &mut work);
    }
    let scale = mq / sum(&mb);
    let peak = mb.iter().cloned().fold(0.0, f64::max) * scale;
    for i in 0..n * nb {
        assert!(
            (q[i] - mb[i] * scale).abs() <= 1e-10 * peak,
            "cell {i}: {} vs {}",
            q[i],
            mb[i] * scale
        );
    }
}

#[test]
fn cross_diffusion_substeps_and_interior_conservation() {
    let (nwh, nwk) = (30usize, 24usize);
    let (dwh, dwk) = (0.25, 0.3);
    let dt = 0.05;
    let d34 = vec![0.6; nwh * nwk];
    assert_eq!(
        cross_substeps(0.6, dt, dwh, dwk),
        (2.0f64 * 0.6 * dt / (dwh * dwk)).ceil() as usize
    );
    // Compactly supported density away from the walls: mass is conserved to round-off.
    let gauss = |cx: f64, cy: f64, s: f64| -> Vec<f64> {
        let mut p = vec![0.0; nwh * nwk];
        for i in 0..nwh {
            for j in 0..nwk {
                let (x, y) = (i as f64 - cx, j as f64 - cy);
                let v = (-(x * x + y * y) / (2.0 * s * s)).exp();
                p[i * nwk + j] = if v > 1e-300 { v } else { 0.0 };
            }
        }
        p
    };
    let mut p = gauss(15.0, 12.0, 2.0);
    for v in p.iter_mut() {
        if *v < 1e-30 {
            *v = 0.0;
        }
    }
    let m0 = sum(&p);
    let mut q = Vec::new();
    let ns = cross_diffusion_explicit(&mut p, nwh, nwk, &d34, dwh, dwk, dt, &mut q);
    assert!(ns >= 1);
    assert!((sum(&p) - m0).abs() <= 1e-13 * m0);
    // Against the wall it moves mass: the change is real and measured, not hidden.
    let mut w = gauss(0.0, 0.0, 2.0);
    let mw = sum(&w);
    cross_diffusion_explicit(&mut w, nwh, nwk, &d34, dwh, dwk, dt, &mut q);
    assert!((sum(&w) - mw).abs() > 1e-6 * mw);
    // Zero D34 is the identity.
    let mut z = gauss(10.0, 10.0, 3.0);
    let z0 = z.clone();
    assert_eq!(
        cross_diffusion_explicit(
            &mut z,
            nwh,
            nwk,
            &vec![0.0; nwh * nwk],
            dwh,
            dwk,
            dt,
            &mut q
        ),
        0
    );
    assert_eq!(z, z0);
}

#[test]
fn cross_diffusion_is_second_order_in_space() {
    // One small explicit step approximates dt * 2 D34 d^2p/dx dy of a Gaussian.
    let d34 = 0.3;
    let mut errs = Vec::new();
    for &n in &[32usize, 64, 128] {
        let (lo, hi) = (-5.0, 5.0);
        let h = (hi - lo) / n as f64;
        let dt = 1e-6;
        let f = |x: f64, y: f64| (-(x * x) / 2.0 - (y * y) / 2.0 + 0.3 * x * y).exp();
        // d^2 f / dx dy for f = exp(g), g = -x^2/2 - y^2/2 + 0.3xy
        let fxy = |x: f64, y: f64| {
            let (gx, gy) = (-x + 0.3 * y, -y + 0.3 * x);
            f(x, y) * (gx * gy + 0.3)
        };
        let mut p = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                p[i * n + j] = f(lo + (i as f64 + 0.5) * h, lo + (j as f64 + 0.5) * h);
            }
        }
        let p0 = p.clone();
        let mut q = Vec::new();
        cross_diffusion_explicit(&mut p, n, n, &vec![d34; n * n], h, h, dt, &mut q);
        let mut e: f64 = 0.0;
        for i in 1..n - 1 {
            for j in 1..n - 1 {
                let (x, y) = (lo + (i as f64 + 0.5) * h, lo + (j as f64 + 0.5) * h);
                let approx = (p[i * n + j] - p0[i * n + j]) / dt;
                e = e.max((approx - 2.0 * d34 * fxy(x, y)).abs());
            }
        }
        errs.push(e);
    }
    let order = (errs[1] / errs[2]).log2();
    // Measured 2.0; the margin covers the pre-asymptotic range.
    let declared = fp_core::operator::cross_diffusion::SPACE_ORDER;
    assert!(order > declared - 0.2, "observed order {order} ({errs:?})");
}

#[test]
fn fast_expm1_matches_the_c_library_to_a_few_ulp() {
    use fp_core::operator::chang_cooper::expm1_nonpositive;
    let mut worst: f64 = 0.0;
    let mut x = -1e-300f64;
    while x > -750.0 {
        let want = x.exp_m1();
        let got = expm1_nonpositive(x);
        let ulp = f64::EPSILON * want.abs().max(f64::MIN_POSITIVE);
        worst = worst.max((got - want).abs() / ulp);
        x *= 1.013;
    }
    assert!(worst <= 4.0, "worst error {worst} ulp");
    assert_eq!(expm1_nonpositive(0.0), 0.0);
    assert_eq!(expm1_nonpositive(f64::NEG_INFINITY), -1.0);
    assert_eq!(expm1_nonpositive(-800.0), -1.0);
}

#[test]
fn fused_chang_cooper_sweep_equals_the_assembled_tridiagonal_solve() {
    let mut rng = StdRng::seed_from_u64(5);
    let (n, nb, dw, dt) = (37usize, 5usize, 0.3, 0.07);
    let b: Vec<f64> = (0..(n + 1) * nb)
        .map(|_| rng.random_range(-20.0..20.0))
        .collect();
    let d: Vec<f64> = (0..(n + 1) * nb)
        .map(|_| rng.random_range(0.0..2.0))
        .collect();
    let p0: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
    let mut fused = p0.clone();
    chang_cooper_implicit(
        &mut fused,
        n,
        nb,
        &b,
        &d,
        dw,
        dt,
        &mut ChangCooperWork::default(),
    );
    // Assemble rows -a_j p_{j-1} + (1 + a_{j+1} + b_j) p_j - b_{j+1} p_{j+1} = p_j^n.
    let lam = dt / dw;
    let (mut sub, mut diag, mut sup) = (vec![0.0; n * nb], vec![1.0; n * nb], vec![0.0; n * nb]);
    for f in 1..n {
        for l in 0..nb {
            let (a, bw) = chang_cooper_weights(b[f * nb + l], d[f * nb + l], dw);
            diag[(f - 1) * nb + l] += lam * a;
            sup[(f - 1) * nb + l] = -lam * bw;
            diag[f * nb + l] += lam * bw;
            sub[f * nb + l] = -lam * a;
        }
    }
    let mut x = p0.clone();
    solve_tridiagonal_batched(&sub, &diag, &sup, &mut x, n, nb, &mut vec![0.0; n * nb]);
    for i in 0..n * nb {
        assert!(
            (x[i] - fused[i]).abs() <= 1e-13 * (1.0 + x[i].abs()),
            "cell {i}: {} vs {}",
            fused[i],
            x[i]
        );
    }
}

/// A block whose lanes have the same drift and diffusion shares one matrix: found so,
/// kept as one lane's weights, and solved with them bitwise as with the full matrix; a
/// single lane's drift 1e-12 off at one face is not taken for shared.
#[test]
fn shared_chang_cooper_matrix_solves_bitwise_as_the_full_one() {
    let mut rng = StdRng::seed_from_u64(11);
    let mut work = ChangCooperWork::default();
    for (n, nb) in [(2usize, 1usize), (2, 7), (9, 8), (37, 13)] {
        let (dw, dt) = (0.3, 0.07);
        let (mut b, mut d) = (vec![0.0; (n + 1) * nb], vec![0.0; (n + 1) * nb]);
        for f in 0..=n {
            let (bf, df) = (rng.random_range(-20.0..20.0), rng.random_range(0.0..2.0));
            b[f * nb..(f + 1) * nb].fill(bf);
            d[f * nb..(f + 1) * nb].fill(df);
        }
        let mut faces = vec![0.0; matrix_len(n, nb)];
        chang_cooper_matrix(n, nb, &b, &d, dw, dt, &mut faces);
        assert!(lanes_share_weights(&faces, nb), "n {n}, nb {nb}");
        let mut one = vec![0.0; shared_matrix_len(n)];
        shared_weights(&faces, n, nb, &mut one);
        let p0: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
        let (mut full, mut shared) = (p0.clone(), p0);
        chang_cooper_solve(&mut full, n, nb, &faces, &mut work);
        chang_cooper_solve_shared(&mut shared, n, nb, &one, &mut work);
        assert!(
            full.iter()
                .zip(&shared)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "n {n}, nb {nb}: the shared solve differs"
        );
        if nb > 1 {
            // The last lane's drift 1e-12 off at an interior face.
            let f = n / 2;
            b[f * nb + nb - 1] *= 1.0 + 1e-12;
            chang_cooper_matrix(n, nb, &b, &d, dw, dt, &mut faces);
            assert!(
                !lanes_share_weights(&faces, nb),
                "n {n}, nb {nb}: one lane differs"
            );
        }
    }
}

#[test]
fn blocked_layout_is_a_bijection_with_ragged_blocks() {
    use fp_core::layout::Blocking;
    for n in [
        [5usize, 7, 9, 11],
        [4, 4, 4, 8],
        [12, 1, 10, 1],
        [3, 3, 3, 3],
    ] {
        let blk = Blocking::new(n);
        let len: usize = n.iter().product();
        let mut seen = vec![false; len];
        for i0 in 0..n[0] {
            for i1 in 0..n[1] {
                for i2 in 0..n[2] {
                    for i3 in 0..n[3] {
                        let k = blk.index([i0, i1, i2, i3]);
                        assert!(
                            k < len && !seen[k],
                            "{n:?}: index {k} repeated or out of range"
                        );
                        seen[k] = true;
                    }
                }
            }
        }
        let c: Vec<f64> = (0..len).map(|i| i as f64).collect();
        let mut b = vec![0.0; len];
        let mut back = vec![0.0; len];
        blk.to_blocked(&c, &mut b);
        blk.to_c_order(&b, &mut back);
        assert_eq!(c, back);
        // C order is itself a blocking.
        let co = Blocking::c_order(n);
        assert!((0..len).all(|i| co.index([
            i / (n[1] * n[2] * n[3]),
            i / (n[2] * n[3]) % n[1],
            i / n[3] % n[2],
            i % n[3]
        ]) == i));
    }
}

/// The angle kernels process wide blocks in strips of lanes (to stay in cache): every lane
/// must come out bitwise as if advanced alone, on the circle and on a window, for
/// strip-straddling widths, with and without sub-cycling; the edge exits are the lane-order
/// sums (bitwise for one sub-step, where that is the only order; to round-off with several,
/// which the block sums per sub-step).
#[test]
fn wide_blocks_give_each_lane_the_result_it_has_alone() {
    use fp_core::operator::advection::advect_lanes;
    use fp_core::operator::remap::{remap_lanes, RemapWork};
    let mut rng = StdRng::seed_from_u64(11);
    for &(n, nb) in &[(24usize, 70usize), (9, 33), (40, 64)] {
        let p0: Vec<f64> = (0..n * nb).map(|_| rng.random::<f64>()).collect();
        for cmax in [0.8, 2.5] {
            let c: Vec<f64> = (0..nb).map(|_| rng.random_range(-cmax..cmax)).collect();
            for periodic in [true, false] {
                let (mut wa, mut wr) = (AdvectionWork::default(), RemapWork::default());
                let mut pa = p0.clone();
                let lim = Limiter::VanLeer;
                let (_, ea) = advect_lanes(&mut pa, n, nb, &c, 0.8, lim, periodic, &mut wa);
                let mut pr = p0.clone();
                let er = remap_lanes(&mut pr, n, nb, &c, periodic, &mut wr);
                let (mut sa, mut sr) = ([0.0f64; 2], [0.0f64; 2]);
                for l in 0..nb {
                    let lane: Vec<f64> = (0..n).map(|i| p0[i * nb + l]).collect();
                    let cl = &c[l..=l];
                    let mut qa = lane.clone();
                    let (_, e1) = advect_lanes(&mut qa, n, 1, cl, 0.8, lim, periodic, &mut wa);
                    let mut qr = lane;
                    let e2 = remap_lanes(&mut qr, n, 1, cl, periodic, &mut wr);
                    for i in 0..n {
                        let at = format!("n={n} nb={nb} c<{cmax} lane {l} cell {i}");
                        assert_eq!(pa[i * nb + l].to_bits(), qa[i].to_bits(), "advection {at}");
                        assert_eq!(pr[i * nb + l].to_bits(), qr[i].to_bits(), "remap {at}");
                    }
                    for k in 0..2 {
                        sa[k] += e1[k];
                        sr[k] += e2[k];
                    }
                }
                for (got, want, what) in [(ea, sa, "advection"), (er, sr, "remap")] {
                    for k in 0..2 {
                        if cmax < 1.0 {
                            assert_eq!(got[k], want[k], "{what} exit {k}, n={n} nb={nb}");
                        } else {
                            let tol = 1e-14 * want[k].abs().max(1e-300);
                            assert!((got[k] - want[k]).abs() <= tol, "{what} exit {k}");
                        }
                    }
                    if !periodic {
                        assert!(got[0] + got[1] > 0.0, "{what}: mass left the window");
                    }
                }
            }
        }
    }
}
