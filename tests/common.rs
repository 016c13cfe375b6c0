//! Fixtures shared by the integration tests' modules (`use crate::common;`).
#![allow(dead_code)]

use fp_core::model::linear::LinearModel;
use fp_core::model::VelDiffusion;

/// A linear-oscillator case with its exact Gaussian solution (`fp_core::exact`).
pub struct Case {
    pub model: LinearModel,
    pub mean: [f64; 4],
    pub std: [f64; 4],
    pub t_end: f64,
}

impl Case {
    /// Exact mean and covariance at `t_end` (`fp_core::exact::linear_moments`).
    pub fn exact_moments(&self) -> ([f64; 4], [[f64; 4]; 4]) {
        let mut s0 = [[0.0; 4]; 4];
        for i in 0..4 {
            s0[i][i] = self.std[i] * self.std[i];
        }
        let dd = self.model.diffusion;
        let mut d = [[0.0; 4]; 4];
        d[2][2] = dd.d33;
        d[2][3] = dd.d34;
        d[3][2] = dd.d34;
        d[3][3] = dd.d44;
        fp_core::exact::linear_moments(self.model.drift_matrix(), d, self.mean, s0, self.t_end)
    }
}

/// The 4D reference oscillator (`LinearModel::reference_oscillator`).
pub fn case_4d() -> Case {
    Case {
        model: LinearModel::reference_oscillator(),
        mean: [0.3, -0.2, 0.0, 0.5],
        std: [0.45, 0.4, 0.6, 0.5],
        t_end: 0.5,
    }
}

/// The 1-DOF subsystem (k = 4, g = 0.8, D = 0.4) on a 4D grid with dummy knee axes.
pub fn case_1dof() -> Case {
    Case {
        model: LinearModel {
            stiffness: [4.0, 0.0],
            damping: [0.8, 0.0],
            diffusion: VelDiffusion {
                d33: 0.4,
                d34: 0.0,
                d44: 0.0,
            },
        },
        mean: [0.4, 0.0, -0.5, 0.0],
        std: [0.25, 1.0, 0.8, 1.0],
        t_end: 1.0,
    }
}

/// Complementary standard normal CDF, `P(Z > z)`, by Simpson's rule on `[z, z + 12]`
/// (accurate to 1e-10 for the arguments of the tests).
pub fn normal_sf(z: f64) -> f64 {
    let n = 20000;
    let h = 12.0 / n as f64;
    let f = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let mut s = f(z) + f(z + 12.0);
    for i in 1..n {
        s += f(z + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

/// Free flight (no forces, no noise) from `N(mean, diag(std^2))` toward the window
/// `[lo, hi]` of `theta`: `theta(t) ~ N(m_theta + m_omega t, s_theta^2 + s_omega^2 t^2)`.
pub struct FreeFlightWindow {
    pub model: LinearModel,
    pub mean: [f64; 4],
    pub std: [f64; 4],
    pub window: [f64; 2],
    pub t: f64,
}

impl FreeFlightWindow {
    pub fn new() -> Self {
        FreeFlightWindow {
            model: LinearModel {
                stiffness: [0.0, 0.0],
                damping: [0.0, 0.0],
                diffusion: VelDiffusion::default(),
            },
            mean: [0.0, 0.0, 1.0, 0.0],
            std: [0.2, 1.0, 0.5, 1.0],
            window: [-1.0, 1.0],
            t: 0.8,
        }
    }

    /// Exact `(P(exit through lo), P(exit through hi))` by time `t` (the crossing is
    /// monotone in free flight with one velocity per path).
    pub fn exact_exits(&self) -> (f64, f64) {
        let (m, s) = (self.mean, self.std);
        let mu = m[0] + m[2] * self.t;
        let sd = (s[0] * s[0] + (s[2] * self.t) * (s[2] * self.t)).sqrt();
        (
            normal_sf((mu - self.window[0]) / sd),
            normal_sf((self.window[1] - mu) / sd),
        )
    }
}

/// `f` run on a rayon pool of `threads` threads (for results that must not depend on it).
pub fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

/// A test's scratch directory under the system's temporary directory, named by `tag` and
/// the process: emptied when made, removed when dropped unless the thread is panicking
/// (a failed test keeps its files to look at).
pub struct Scratch(pub std::path::PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("fpgait-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}
