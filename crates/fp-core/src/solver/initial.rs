//! The initial density: a Gaussian with diagonal covariance, as point values (`paper`)
//! or cell averages (`high_order`, 8-point Gauss–Legendre on 4 sub-intervals per cell),
//! on a fixed or a sheared (moving-frame) grid, normalized so `sum p dV = 1`.

use rayon::prelude::*;

use crate::grid::{alloc_density, wrap_angle, Axis, Grid};

/// A Gaussian with diagonal covariance sampled at the cell centres (periodic angles by
/// their nearest periodic image of the mean), normalized so `sum p dV = 1`: the initial
/// condition of the `paper` scheme, whose cell values are point values.
pub fn gaussian_density(grid: &Grid, mean: [f64; 4], std: [f64; 4]) -> Vec<f64> {
    gaussian(grid, mean, std, false)
}

/// The cell averages of a Gaussian with diagonal covariance (periodic angles wrapped),
/// normalized so `sum p dV = 1`: the initial condition of the `high_order` scheme, whose
/// cell values are cell averages. Each axis factor is integrated over the cell by
/// 8-point Gauss–Legendre quadrature on 4 sub-intervals (error far below 1e-12 for cells
/// up to two standard deviations wide).
pub fn gaussian_cell_averages(grid: &Grid, mean: [f64; 4], std: [f64; 4]) -> Vec<f64> {
    gaussian(grid, mean, std, true)
}

/// [`gaussian_density`] or [`gaussian_cell_averages`] as `scheme` needs.
pub fn initial_gaussian(
    grid: &Grid,
    mean: [f64; 4],
    std: [f64; 4],
    scheme: crate::scheme::Scheme,
) -> Vec<f64> {
    gaussian(grid, mean, std, scheme.cell_averages())
}

fn gaussian(grid: &Grid, mean: [f64; 4], std: [f64; 4], averages: bool) -> Vec<f64> {
    let [_nh, nk, nwh, nwk] = grid.n;
    let pl = nwh * nwk;
    // Gauss–Legendre nodes and weights on [-1, 1], 8 points.
    const X: [f64; 4] = [
        0.183_434_642_495_649_8,
        0.525_532_409_916_329,
        0.796_666_477_413_626_7,
        0.960_289_856_497_536_3,
    ];
    const W: [f64; 4] = [
        0.362_683_783_378_362,
        0.313_706_645_877_887_3,
        0.222_381_034_453_374_5,
        0.101_228_536_290_376_3,
    ];
    let axis_vals = |ax: Axis| -> Vec<f64> {
        let a = ax as usize;
        let wrap = a < 2 && grid.periodic[a];
        let g = |x: f64| -> f64 {
            let mut dx = x - mean[a];
            if wrap {
                dx = wrap_angle(dx);
            }
            (-0.5 * (dx / std[a]).powi(2)).exp()
        };
        (0..grid.n[a])
            .map(|j| {
                if grid.n[a] == 1 {
                    return 1.0;
                }
                if !averages {
                    return g(grid.centre(ax, j));
                }
                const SUB: usize = 4;
                let h = grid.d[a] / SUB as f64;
                let mut s = 0.0;
                for q in 0..SUB {
                    let c = grid.face(ax, j) + (q as f64 + 0.5) * h;
                    for k in 0..4 {
                        s += W[k] * (g(c - 0.5 * h * X[k]) + g(c + 0.5 * h * X[k]));
                    }
                }
                s * 0.5 / SUB as f64
            })
            .collect()
    };
    let g: Vec<Vec<f64>> = [Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK]
        .into_iter()
        .map(axis_vals)
        .collect();
    let mut p = alloc_density(grid.cells());
    if grid.kshear != 0.0 {
        // Sheared knee velocity (moving frame): `omega_k = v + s omega_h`, so the velocity
        // factor `g_3(omega_h) g_4(v + s omega_h)` is not a product over the grid axes;
        // its cell averages are taken by the same Gauss–Legendre rule in both directions.
        let pw = sheared_velocity_factor(grid, mean, std, averages, &X, &W);
        p.par_chunks_mut(pl).enumerate().for_each(|(ip, plane)| {
            let (a, b) = (ip / nk, ip % nk);
            let ab = g[0][a] * g[1][b];
            for (v, &w) in plane.iter_mut().zip(&pw) {
                *v = ab * w;
            }
        });
    } else {
        p.par_chunks_mut(pl).enumerate().for_each(|(ip, plane)| {
            let (a, b) = (ip / nk, ip % nk);
            let ab = g[0][a] * g[1][b];
            for i in 0..nwh {
                for j in 0..nwk {
                    plane[i * nwk + j] = ab * g[2][i] * g[3][j];
                }
            }
        });
    }
    let s: f64 = p
        .par_chunks(pl)
        .map(|c| c.iter().sum::<f64>())
        .collect::<Vec<_>>()
        .iter()
        .sum();
    let f = 1.0 / (s * grid.dv());
    p.par_iter_mut().for_each(|v| *v *= f);
    p
}

/// Cell values of `exp(-(w - m_3)^2 / 2 s_3^2 - (v + k w - m_4)^2 / 2 s_4^2)` on the
/// `(omega_h, v)` plane of a sheared grid (`k = grid.kshear`): centre values, or cell
/// averages by 8-point Gauss–Legendre on 4 sub-intervals per direction.
fn sheared_velocity_factor(
    grid: &Grid,
    mean: [f64; 4],
    std: [f64; 4],
    averages: bool,
    x: &[f64; 4],
    w: &[f64; 4],
) -> Vec<f64> {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let k = grid.kshear;
    let f = |wh: f64, v: f64| -> f64 {
        let a = (wh - mean[2]) / std[2];
        let b = (v + k * wh - mean[3]) / std[3];
        (-0.5 * (a * a + b * b)).exp()
    };
    const SUB: usize = 4;
    // Nodes and weights on [0, 1] of the composite rule.
    let mut nodes = Vec::with_capacity(8 * SUB);
    for q in 0..SUB {
        for i in 0..4 {
            for sgn in [-1.0, 1.0] {
                nodes.push((
                    (q as f64 + 0.5 + sgn * 0.5 * x[i]) / SUB as f64,
                    w[i] * 0.5 / SUB as f64,
                ));
            }
        }
    }
    let mut out = vec![0.0; nwh * nwk];
    out.par_chunks_mut(nwk).enumerate().for_each(|(i, row)| {
        for (j, r) in row.iter_mut().enumerate() {
            if !averages {
                *r = f(grid.centre(Axis::OmegaH, i), grid.centre(Axis::OmegaK, j));
                continue;
            }
            let (a0, b0) = (grid.face(Axis::OmegaH, i), grid.face(Axis::OmegaK, j));
            let mut s = 0.0;
            for &(u, wu) in &nodes {
                let wh = a0 + u * grid.d[2];
                for &(t, wt) in &nodes {
                    s += wu * wt * f(wh, b0 + t * grid.d[3]);
                }
            }
            *r = s;
        }
    });
    out
}
