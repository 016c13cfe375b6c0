//! Positive velocity-plane diffusion for any noise correlation: Selling's lattice
//! decomposition (stage 5 of `high_order` on a moving frame).
//!
//! **Equation.** `p_t = d_h^2 (D33 p) + 2 d_h d_k (D34 p) + d_k^2 (D44 p)` on one
//! `(omega_h, omega_k)` plane, with zero-flux walls.
//!
//! **Why.** The diagonal splitting of [`crate::operator::cross_diffusion`] is positive only
//! when `|D34| <= D33 dwk/dwh` and `|D34| <= D44 dwh/dwk`; for strongly correlated noise
//! (the two-link leg, where the mass matrix couples hip and knee) no cell aspect ratio
//! satisfies both over a plane. A monotone stencil then has to reach beyond the nearest
//! diagonal neighbours.
//!
//! **Discretization.** In cell-index units the tensor is `A = M^-1 D M^-1`,
//! `M = diag(dwh, dwk)`. Selling's algorithm finds a *superbase* `(b0, b1, b2)` of `Z^2`
//! (`b0 + b1 + b2 = 0`) that is obtuse for `A` (`<b_i, A b_j> <= 0` for `i != j`); then
//!
//! ```text
//! A = sum_k lambda_k e_k e_k^T,   lambda_k = -<b_i, A b_j> >= 0,   e_k = b_k rotated by 90 deg
//! ```
//!
//! (`{i, j, k} = {0, 1, 2}`), a decomposition into at most three lattice directions with
//! non-negative weights. Directions along an axis stay in the implicit axis diffusions
//! (whose coefficients are reduced by what the other directions carry, with the matching
//! Itô drift correction, as in [`crate::operator::cross_diffusion::split_cross_diffusion`]);
//! every other direction `e` becomes the flux-form second difference
//!
//! ```text
//! flux from x to x + e:   g = dt (lambda_x p_x - lambda_{x+e} p_{x+e})
//! ```
//!
//! (pairs across a wall do not exist: zero flux), consistent with `(e . grad)^2 (lambda p)`
//! at second order. The superbase is chosen once per plane from the plane's mean tensor;
//! the weights are evaluated per cell with it. Where a weight comes out negative (the
//! tensor varies so much over the plane that one superbase does not fit it) it is set to
//! zero, the unrepresented part goes to the central mixed difference, and the cell is
//! counted as a violation, exactly as for the diagonal splitting.
//!
//! **Stability and positivity.** SSP-RK2 (Heun), sub-cycled so that each Euler stage has
//! `2 dt_sub sum_k lambda_k(x) <= 1` at every cell: every cell then loses at most that
//! fraction of its mass, so each stage and their convex combination are non-negative.
//! Mass is conserved to round-off (the fluxes are antisymmetric).
//!
//! **Order.** Second order in the cell sizes (the error constant grows with `|e|^2`, i.e.
//! with the correlation); second order in time.
//!
//! References: E. Selling, J. Reine Angew. Math. 77 (1874) 143–229; J. Fehrenbach,
//! J.-M. Mirebeau, J. Math. Imaging Vis. 49 (2014) 123–147 (sparse non-negative stencils
//! for anisotropic diffusion); J. H. Conway, N. J. A. Sloane, Proc. R. Soc. A 436 (1992)
//! 55–68 (superbases and Voronoi's reduction).

/// Order in the cell size this operator is built for: flux-form second differences along
/// the lattice directions, second order in the cell sizes; SSP-RK2, second order in time.
pub const SPACE_ORDER: f64 = 2.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 2.0;

/// Selling's obtuse superbase of the symmetric positive definite `a` (index units).
/// At most 64 reduction steps (a semi-definite tensor may not reduce further; the
/// weights then show it by going negative).
pub fn selling_superbase(a: [[f64; 2]; 2]) -> [[i64; 2]; 3] {
    let dot = |u: [i64; 2], v: [i64; 2]| -> f64 {
        let (u0, u1, v0, v1) = (u[0] as f64, u[1] as f64, v[0] as f64, v[1] as f64);
        u0 * (a[0][0] * v0 + a[0][1] * v1) + u1 * (a[1][0] * v0 + a[1][1] * v1)
    };
    let tol = 1e-14 * (a[0][0].abs() + a[1][1].abs());
    let mut b = [[1i64, 0], [0, 1], [-1, -1]];
    for _ in 0..64 {
        let mut changed = false;
        for (i, j) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if dot(b[i], b[j]) > tol {
                let k = 3 - i - j;
                let (bi, bj) = (b[i], b[j]);
                b[i] = [-bi[0], -bi[1]];
                b[k] = [bi[0] - bj[0], bi[1] - bj[1]];
                changed = true;
                break;
            }
        }
        if !changed {
            break;
        }
    }
    b
}

/// The weights and directions of [`selling_superbase`]: `(lambda_k, e_k)` for `k = 0..3`.
pub fn selling_decomposition(a: [[f64; 2]; 2], b: &[[i64; 2]; 3]) -> [(f64, [i64; 2]); 3] {
    let dot = |u: [i64; 2], v: [i64; 2]| -> f64 {
        let (u0, u1, v0, v1) = (u[0] as f64, u[1] as f64, v[0] as f64, v[1] as f64);
        u0 * (a[0][0] * v0 + a[0][1] * v1) + u1 * (a[1][0] * v0 + a[1][1] * v1)
    };
    let mut out = [(0.0, [0i64; 2]); 3];
    for (k, o) in out.iter_mut().enumerate() {
        let (i, j) = match k {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        *o = (-dot(b[i], b[j]), [-b[k][1], b[k][0]]);
    }
    out
}

/// The lattice splitting of one plane, from [`split_lattice`].
#[derive(Debug, Clone, Default)]
pub struct LatticeSplit {
    /// Off-axis stencil vectors `(a, b)`, `a >= 1`: cell offsets along `omega_h`, `omega_k`.
    pub dirs: Vec<(usize, isize)>,
    /// For each direction, its weight at every cell (1/s).
    pub lambda: Vec<Vec<f64>>,
    /// What the stencil cannot carry, as a `D34` for the central mixed difference
    /// (zero where the decomposition holds).
    pub residual: Vec<f64>,
    /// Cells where a weight had to be clipped (`residual != 0`).
    pub violations: usize,
    red_h: Vec<f64>,
    red_k: Vec<f64>,
    tensors: Vec<[[f64; 2]; 2]>,
    scratch: Vec<f64>,
}

/// Split the plane's velocity diffusion (coefficients in [`crate::model::PlaneCoeffs`]
/// layout) into reduced axis diffusions (`dh`, `dk` reduced in place, `bh`, `bk` given the
/// Itô correction of the reduction) and off-axis lattice directions (`out`).
#[allow(clippy::too_many_arguments)]
pub fn split_lattice(
    nwh: usize,
    nwk: usize,
    d34: &[f64],
    bh: &mut [f64],
    dh: &mut [f64],
    bk: &mut [f64],
    dk: &mut [f64],
    dwh: f64,
    dwk: f64,
    out: &mut LatticeSplit,
) {
    let pl = nwh * nwk;
    out.dirs.clear();
    out.residual.clear();
    out.residual.resize(pl, 0.0);
    out.violations = 0;
    if nwh < 2 || nwk < 2 || d34.iter().all(|&v| v == 0.0) {
        out.lambda.clear();
        return;
    }
    // Cell values of D33, D44: the mean of the interior faces around each cell.
    fn cell(faces: &[f64], n_ax: usize, at: impl Fn(usize) -> usize, i: usize) -> f64 {
        let (mut s, mut c) = (0.0, 0.0);
        if i > 0 {
            s += faces[at(i)];
            c += 1.0;
        }
        if i + 1 < n_ax {
            s += faces[at(i + 1)];
            c += 1.0;
        }
        s / c
    }
    // A plane whose diffusion does not vary (the two-link D depends on the angles only):
    // one decomposition serves every cell.
    let uniform = d34.iter().all(|&v| v == d34[0])
        && dh[nwk..nwh * nwk].iter().all(|&v| v == dh[nwk])
        && dk[nwh..nwk * nwh].iter().all(|&v| v == dk[nwh]);
    let mut at = std::mem::take(&mut out.tensors);
    at.clear();
    let mut mean = [[0.0; 2]; 2];
    if uniform {
        let a = [
            [dh[nwk] / (dwh * dwh), d34[0] / (dwh * dwk)],
            [d34[0] / (dwh * dwk), dk[nwh] / (dwk * dwk)],
        ];
        mean = a;
        at.push(a);
    } else {
        for i in 0..nwh {
            for j in 0..nwk {
                let d33 = cell(dh, nwh, |f| f * nwk + j, i);
                let d44 = cell(dk, nwk, |f| f * nwh + i, j);
                let a = [
                    [d33 / (dwh * dwh), d34[i * nwk + j] / (dwh * dwk)],
                    [d34[i * nwk + j] / (dwh * dwk), d44 / (dwk * dwk)],
                ];
                for r in 0..2 {
                    for c in 0..2 {
                        mean[r][c] += a[r][c] / pl as f64;
                    }
                }
                at.push(a);
            }
        }
    }
    let base = selling_superbase(mean);
    let proto = selling_decomposition(mean, &base);
    // Off-axis directions of the plane's decomposition, with a >= 1.
    let mut which = Vec::new();
    for (k, &(_, e)) in proto.iter().enumerate() {
        if e[0] == 0 || e[1] == 0 {
            continue;
        }
        let (a, b) = if e[0] > 0 {
            (e[0], e[1])
        } else {
            (-e[0], -e[1])
        };
        if a as usize >= nwh || b.unsigned_abs() as usize >= nwk {
            continue;
        }
        out.dirs.push((a as usize, b as isize));
        which.push(k);
    }
    out.lambda.resize(out.dirs.len(), Vec::new());
    out.red_h.clear();
    out.red_h.resize(pl, 0.0);
    out.red_k.clear();
    out.red_k.resize(pl, 0.0);
    // Weights, reductions and what is left for the central difference at one cell.
    let weigh = |a: &[[f64; 2]; 2], d34c: f64, dirs: &[(usize, isize)]| {
        let w = selling_decomposition(*a, &base);
        let (mut rh, mut rk, mut off) = (0.0, 0.0, 0.0);
        let mut clipped = false;
        let mut lams = [0.0; 3];
        for (m, &k) in which.iter().enumerate() {
            let (lam, _) = w[k];
            let lam = if lam < 0.0 {
                clipped = true;
                0.0
            } else {
                lam
            };
            let (ea, eb) = (dirs[m].0 as f64, dirs[m].1 as f64);
            lams[m] = lam;
            rh += lam * ea * ea * dwh * dwh;
            rk += lam * eb * eb * dwk * dwk;
            off += lam * ea * eb * dwh * dwk;
        }
        // An axis direction with a negative weight: the reduced axis diffusion would be
        // negative; it is clipped at 0 below.
        for (k, &(lam, e)) in w.iter().enumerate() {
            if !which.contains(&k) && lam < 0.0 && (e[0] == 0 || e[1] == 0) {
                clipped = true;
            }
        }
        (lams, rh, rk, if clipped { Some(d34c - off) } else { None })
    };
    if uniform {
        let (lams, rh, rk, res) = weigh(&at[0], d34[0], &out.dirs);
        for (m, l) in out.lambda.iter_mut().enumerate() {
            l.clear();
            l.resize(pl, lams[m]);
        }
        out.red_h.fill(rh);
        out.red_k.fill(rk);
        if let Some(r) = res {
            out.residual.fill(r);
            out.violations = pl;
        }
    } else {
        for l in out.lambda.iter_mut() {
            l.clear();
            l.resize(pl, 0.0);
        }
        for (c, a) in at.iter().enumerate() {
            let (lams, rh, rk, res) = weigh(a, d34[c], &out.dirs);
            for (m, l) in out.lambda.iter_mut().enumerate() {
                l[c] = lams[m];
            }
            out.red_h[c] = rh;
            out.red_k[c] = rk;
            if let Some(r) = res {
                out.residual[c] = r;
                out.violations += 1;
            }
        }
    }
    out.tensors = at;
    crate::operator::cross_diffusion::reduce_axis_diffusions(
        nwh,
        nwk,
        &out.red_h,
        1.0,
        &out.red_k,
        1.0,
        bh,
        dh,
        bk,
        dk,
        dwh,
        dwk,
        &mut out.scratch,
    );
}

/// The off-axis part of [`split_lattice`] for `dt` on one plane (see the module doc).
/// Returns the sub-step count (0 when there is nothing to do).
pub fn lattice_diffusion(
    p: &mut [f64],
    nwh: usize,
    nwk: usize,
    split: &LatticeSplit,
    dt: f64,
    work: &mut Vec<f64>,
) -> usize {
    assert_eq!(p.len(), nwh * nwk);
    if split.dirs.is_empty() || dt == 0.0 {
        return 0;
    }
    let pl = nwh * nwk;
    let mut rate = 0.0f64;
    for c in 0..pl {
        let s: f64 = split.lambda.iter().map(|l| l[c]).sum();
        rate = rate.max(2.0 * s);
    }
    if rate == 0.0 {
        return 0;
    }
    let ns = ((rate * dt).ceil() as usize).max(1);
    let k = dt / ns as f64;
    work.clear();
    work.resize(2 * pl, 0.0);
    let (p1, p2) = work.split_at_mut(pl);
    let euler = |src: &[f64], dst: &mut [f64]| {
        dst.copy_from_slice(src);
        for (m, &(a, b)) in split.dirs.iter().enumerate() {
            let lam = &split.lambda[m];
            // Pairs (i, j) -- (i + a, j + b): x runs over columns jx, y over jx + b.
            let (jx0, jy0, len) = if b >= 0 {
                (0usize, b as usize, nwk - b as usize)
            } else {
                ((-b) as usize, 0usize, nwk - (-b) as usize)
            };
            for i in 0..nwh - a {
                let (x0, y0) = (i * nwk, (i + a) * nwk);
                let (top, bot) = dst.split_at_mut(y0);
                let dx = &mut top[x0 + jx0..x0 + jx0 + len];
                let dy = &mut bot[jy0..jy0 + len];
                let sx = &src[x0 + jx0..x0 + jx0 + len];
                let sy = &src[y0 + jy0..y0 + jy0 + len];
                let lx = &lam[x0 + jx0..x0 + jx0 + len];
                let ly = &lam[y0 + jy0..y0 + jy0 + len];
                exchange(k, (lx, sx), (ly, sy), dx, dy);
            }
        }
    };
    // Heun in Shu–Osher form, p <- (p + E(E(p))) / 2; `p` is only read until the average.
    for _ in 0..ns {
        euler(p, p1);
        euler(p1, p2);
        for (x, &c) in p.iter_mut().zip(p2.iter()) {
            *x = 0.5 * (*x + c);
        }
    }
    ns
}

/// One direction's exchange along a row of pairs: `g = k (lx sx - ly sy)` leaves each
/// `x` cell and enters its `y` partner. Groups of four pairs, each a short fixed loop
/// that compiles to one vector operation per step (a row is a plane's width, about 32
/// pairs, too short for the compiler's own wide unrolled loop, which left most of a row
/// to its scalar remainder), then the remaining pairs one by one; each pair's arithmetic
/// is the same either way.
#[inline(always)]
fn exchange(
    k: f64,
    (lx, sx): (&[f64], &[f64]),
    (ly, sy): (&[f64], &[f64]),
    dx: &mut [f64],
    dy: &mut [f64],
) {
    let n = dx.len();
    assert!(dy.len() == n && lx.len() == n && sx.len() == n && ly.len() == n && sy.len() == n);
    let n4 = n / 4 * 4;
    for j in (0..n4).step_by(4) {
        let (lx, sx, ly, sy) = (
            crate::lanes::group::<4>(lx, j),
            crate::lanes::group::<4>(sx, j),
            crate::lanes::group::<4>(ly, j),
            crate::lanes::group::<4>(sy, j),
        );
        let mut g = [0.0; 4];
        for q in 0..4 {
            g[q] = k * (lx[q] * sx[q] - ly[q] * sy[q]);
        }
        for q in 0..4 {
            dx[j + q] -= g[q];
            dy[j + q] += g[q];
        }
    }
    for j in n4..n {
        let g = k * (lx[j] * sx[j] - ly[j] * sy[j]);
        dx[j] -= g;
        dy[j] += g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The grouped exchange is the pair-by-pair loop bit for bit, for rows of 0 to 9
    /// pairs (no group, groups and tails of 1 to 3).
    #[test]
    fn grouped_exchange_is_the_pair_loop() {
        let v = |j: usize, s: f64| ((j as f64 + 1.0) * s).sin().abs() + 0.1;
        for n in 0..10 {
            let (lx, sx, ly, sy): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) = (
                (0..n).map(|j| v(j, 0.7)).collect(),
                (0..n).map(|j| v(j, 1.3)).collect(),
                (0..n).map(|j| v(j, 2.1)).collect(),
                (0..n).map(|j| v(j, 0.4)).collect(),
            );
            let (mut dx, mut dy): (Vec<f64>, Vec<f64>) = (
                (0..n).map(|j| v(j, 3.3)).collect(),
                (0..n).map(|j| v(j, 5.9)).collect(),
            );
            let (mut ex, mut ey) = (dx.clone(), dy.clone());
            let k = 0.37;
            super::exchange(k, (&lx, &sx), (&ly, &sy), &mut dx, &mut dy);
            for j in 0..n {
                let g = k * (lx[j] * sx[j] - ly[j] * sy[j]);
                ex[j] -= g;
                ey[j] += g;
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!((bits(&dx), bits(&dy)), (bits(&ex), bits(&ey)), "{n} pairs");
        }
    }

    #[test]
    fn selling_reproduces_the_tensor_with_non_negative_weights() {
        for &(a11, a12, a22) in &[
            (1.0, 0.0, 1.0),
            (1.0, 0.3, 0.5),
            (1.0, -0.95, 1.0),
            (0.2, 2.3, 27.0),
            (6.0, -5.9, 5.9),
        ] {
            let a = [[a11, a12], [a12, a22]];
            let b = selling_superbase(a);
            assert_eq!(
                [b[0][0] + b[1][0] + b[2][0], b[0][1] + b[1][1] + b[2][1]],
                [0, 0]
            );
            let w = selling_decomposition(a, &b);
            let mut r = [[0.0; 2]; 2];
            for &(lam, e) in &w {
                assert!(lam >= -1e-12, "{a:?}: weight {lam}");
                for i in 0..2 {
                    for j in 0..2 {
                        r[i][j] += lam * (e[i] * e[j]) as f64;
                    }
                }
            }
            for i in 0..2 {
                for j in 0..2 {
                    assert!(
                        (r[i][j] - a[i][j]).abs() < 1e-12 * (a11 + a22),
                        "{a:?} -> {r:?}"
                    );
                }
            }
        }
    }
}
