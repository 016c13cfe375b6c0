//! Exact answers the solver is tested against (docs/method.md, "Exact answers").
//!
//! For linear drift `a = A x` and constant diffusion `D` (zero in the angle block) a
//! Gaussian stays Gaussian with `m' = A m`, `S' = A S + S A^T + 2 D`. These ODEs are
//! integrated here by RK4 with steps far below the solver's error (`h = 1e-4` s; the RK4
//! error is then below 1e-14 relative for the models used in tests).

/// Mean and covariance of the linear SDE at time `t`, from `m0`, `s0`.
pub fn linear_moments(
    a: [[f64; 4]; 4],
    d: [[f64; 4]; 4],
    m0: [f64; 4],
    s0: [[f64; 4]; 4],
    t: f64,
) -> ([f64; 4], [[f64; 4]; 4]) {
    type M = [[f64; 4]; 4];
    let f = |m: &[f64; 4], s: &M| -> ([f64; 4], M) {
        let mut dm = [0.0; 4];
        let mut ds = [[0.0; 4]; 4];
        for i in 0..4 {
            for k in 0..4 {
                dm[i] += a[i][k] * m[k];
            }
            for j in 0..4 {
                let mut v = 2.0 * d[i][j];
                for k in 0..4 {
                    v += a[i][k] * s[k][j] + s[i][k] * a[j][k];
                }
                ds[i][j] = v;
            }
        }
        (dm, ds)
    };
    let n = ((t / 1e-4).ceil() as usize).max(1);
    let h = t / n as f64;
    let (mut m, mut s) = (m0, s0);
    let axpy = |m: &[f64; 4], s: &M, dm: &[f64; 4], ds: &M, c: f64| -> ([f64; 4], M) {
        let mut m2 = *m;
        let mut s2 = *s;
        for i in 0..4 {
            m2[i] += c * dm[i];
            for j in 0..4 {
                s2[i][j] += c * ds[i][j];
            }
        }
        (m2, s2)
    };
    for _ in 0..n {
        let (k1m, k1s) = f(&m, &s);
        let (m2, s2) = axpy(&m, &s, &k1m, &k1s, 0.5 * h);
        let (k2m, k2s) = f(&m2, &s2);
        let (m3, s3) = axpy(&m, &s, &k2m, &k2s, 0.5 * h);
        let (k3m, k3s) = f(&m3, &s3);
        let (m4, s4) = axpy(&m, &s, &k3m, &k3s, h);
        let (k4m, k4s) = f(&m4, &s4);
        for i in 0..4 {
            m[i] += h / 6.0 * (k1m[i] + 2.0 * k2m[i] + 2.0 * k3m[i] + k4m[i]);
            for j in 0..4 {
                s[i][j] += h / 6.0 * (k1s[i][j] + 2.0 * k2s[i][j] + 2.0 * k3s[i][j] + k4s[i][j]);
            }
        }
    }
    (m, s)
}

/// Largest relative error of the four variances of `cov` against `exact`.
pub fn max_rel_variance_error(
    cov: &[[f64; 4]; 4],
    exact: &[[f64; 4]; 4],
    active: [bool; 4],
) -> f64 {
    (0..4)
        .filter(|&i| active[i])
        .map(|i| ((cov[i][i] - exact[i][i]) / exact[i][i]).abs())
        .fold(0.0, f64::max)
}
