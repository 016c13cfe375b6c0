//! The `lu` route: stationary measure by a row-replaced sparse LU solve, eigenvalues
//! nearest a shift by shift-invert Krylov–Schur (see [`super`]).

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::solvers::SolveCore;
use faer::matrix_free::eigen::{partial_eigen, partial_eigen_scratch, PartialEigenParams};
use faer::matrix_free::LinOp;
use faer::sparse::linalg::solvers::Lu;
use faer::{Conj, Mat, MatMut, MatRef, Par};

use super::Generator;
use crate::error::{FpError, Result};

/// One eigenpair: `lambda` and its eigenvector (real and imaginary parts, C order).
#[derive(Debug, Clone)]
pub struct EigenPair {
    pub re: f64,
    pub im: f64,
    pub vec_re: Vec<f64>,
    pub vec_im: Vec<f64>,
    /// `||L v - lambda v|| / ||v||` (2-norms).
    pub residual: f64,
}

/// Estimate of the sparse LU's peak memory (bytes) for an `n`-cell grid with `d` active
/// axes and `nnz` entries: a nested-dissection-like ordering leaves dense fronts of the
/// separator size `s = n^((d-1)/d)` (A. George, SIAM J. Numer. Anal. 10 (1973) 345–363),
/// so the factors scale with `s^2`; the constant (550 bytes per `s^2`, plus 320 per
/// stored entry) is calibrated on this project's 2-core machine, where the two-link
/// generator's LU route peaked at 41 / 265 / 1267 / 5240 MiB for 2 916 / 9 216 / 22 500 /
/// 46 656 cells (the estimate is 1.1–2.4x above those). Used to refuse grids before
/// factoring.
pub fn lu_memory_estimate(n: usize, d: usize, nnz: usize) -> u64 {
    let s = (n as f64).powf((d as f64 - 1.0) / d as f64);
    (550.0 * s * s + 320.0 * nnz as f64) as u64
}

fn lu_of(m: &faer::sparse::SparseColMat<usize, f64>) -> Result<Lu<usize, f64>> {
    m.sp_lu().map_err(|e| FpError::Spectral {
        detail: format!(
            "the sparse LU of the {}-cell generator failed ({e:?}); for grids this large use \
             the matrix-free route (`--route propagator`)",
            m.nrows()
        ),
    })
}

/// The stationary measure: solves `L p = 0` with row `r0` replaced by `p_{r0} = 1`
/// (a pinned value keeps the matrix as sparse as `L`; a dense mass row would fill the
/// LU), then normalizes to `sum p dV = 1`. `r0` should be a cell where the measure is
/// large (the drivers pass the cell of the rest state). Returns
/// `(p, ||L p||_inf / (max|L| ||p||_inf))`.
pub fn stationary_lu(l: &Generator, dv: f64, r0: usize) -> Result<(Vec<f64>, f64)> {
    let n = l.n;
    let mut trip = Vec::with_capacity(l.nnz() + 1);
    for c in 0..n {
        for k in l.col_ptr[c]..l.col_ptr[c + 1] {
            if l.row_idx[k] != r0 {
                trip.push(faer::sparse::Triplet::new(l.row_idx[k], c, l.val[k]));
            }
        }
    }
    trip.push(faer::sparse::Triplet::new(r0, r0, 1.0));
    let m = faer::sparse::SparseColMat::try_new_from_triplets(n, n, &trip).expect("valid triplets");
    let lu = lu_of(&m)?;
    let mut rhs = Mat::<f64>::zeros(n, 1);
    rhs[(r0, 0)] = 1.0;
    lu.solve_in_place_with_conj(Conj::No, rhs.as_mut());
    let mass: f64 = (0..n).map(|i| rhs[(i, 0)]).sum::<f64>() * dv;
    let p: Vec<f64> = (0..n).map(|i| rhs[(i, 0)] / mass).collect();
    let mut lp = vec![0.0; n];
    l.matvec(&p, &mut lp);
    let lmax = l.val.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let pmax = p.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let res = lp.iter().fold(0.0f64, |m, v| m.max(v.abs())) / (lmax * pmax);
    Ok((p, res))
}

/// `(L - sigma I)^-1` as a faer linear operator.
#[derive(Debug)]
struct ShiftInvert {
    lu: Lu<usize, f64>,
    n: usize,
}

impl LinOp<f64> for ShiftInvert {
    fn apply_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }
    fn nrows(&self) -> usize {
        self.n
    }
    fn ncols(&self) -> usize {
        self.n
    }
    fn apply(&self, mut out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, _par: Par, _s: &mut MemStack) {
        out.copy_from(rhs);
        self.lu.solve_in_place_with_conj(Conj::No, out);
    }
    fn conj_apply(&self, out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, par: Par, s: &mut MemStack) {
        self.apply(out, rhs, par, s)
    }
}

/// Run faer's Krylov–Schur for the `k` largest-magnitude eigenvalues of `op`; returns
/// `(nu, vectors)` for the converged ones.
pub(crate) fn krylov_schur(
    op: &dyn LinOp<f64>,
    n: usize,
    k: usize,
    tol: f64,
    v0: &[f64],
) -> (Vec<faer::c64>, Mat<faer::c64>, usize) {
    let k = k.min(n.saturating_sub(2)).max(1);
    let params = PartialEigenParams {
        min_dim: (2 * k).max(20).min(n),
        max_dim: (4 * k).max(40).min(n),
        max_restarts: 2000,
        ..Default::default()
    };
    let par = Par::Seq;
    let mut mem = MemBuffer::new(partial_eigen_scratch(op, k, par, params));
    let mut vecs = Mat::<faer::c64>::zeros(n, k);
    let mut vals = vec![faer::c64::new(0.0, 0.0); k];
    let mut start = faer::Col::<f64>::zeros(n);
    let nrm = v0.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
    for i in 0..n {
        start[i] = v0[i] / nrm;
    }
    let info = partial_eigen(
        vecs.as_mut(),
        &mut vals,
        op,
        start.as_ref(),
        tol,
        par,
        MemStack::new(&mut mem),
        params,
    );
    (vals, vecs, info.n_converged_eigen)
}

/// Residual `||L v - lambda v|| / ||v||` of a complex pair.
pub(crate) fn residual(l: &Generator, re: f64, im: f64, vr: &[f64], vi: &[f64]) -> f64 {
    let n = l.n;
    let (mut ar, mut ai) = (vec![0.0; n], vec![0.0; n]);
    l.matvec(vr, &mut ar);
    l.matvec(vi, &mut ai);
    let mut num = 0.0;
    let mut den = 0.0;
    for i in 0..n {
        let rr = ar[i] - (re * vr[i] - im * vi[i]);
        let ri = ai[i] - (re * vi[i] + im * vr[i]);
        num += rr * rr + ri * ri;
        den += vr[i] * vr[i] + vi[i] * vi[i];
    }
    (num / den.max(1e-300)).sqrt()
}

/// The `k` eigenvalues of `L` nearest `sigma` (real, not an eigenvalue) by shift-invert.
/// Returns the converged pairs sorted by modulus, and how many converged.
pub fn eigen_shift_invert(
    l: &Generator,
    k: usize,
    sigma: f64,
    tol: f64,
) -> Result<(Vec<EigenPair>, usize)> {
    let n = l.n;
    let lu = lu_of(&l.to_faer(sigma))?;
    let op = ShiftInvert { lu, n };
    // A smooth, positive start vector (a deterministic pseudo-random one would also do).
    let v0: Vec<f64> = (0..n)
        .map(|i| 1.0 + 0.5 * ((i as f64) * 0.754877666).sin())
        .collect();
    let (nu, vecs, conv) = krylov_schur(&op, n, k, tol, &v0);
    let mut pairs = Vec::new();
    for (j, v) in nu.iter().enumerate().take(conv) {
        let den = v.re * v.re + v.im * v.im;
        if den == 0.0 {
            continue;
        }
        // lambda = sigma + 1 / nu.
        let re = sigma + v.re / den;
        let im = -v.im / den;
        let vr: Vec<f64> = (0..n).map(|i| vecs[(i, j)].re).collect();
        let vi: Vec<f64> = (0..n).map(|i| vecs[(i, j)].im).collect();
        let residual = residual(l, re, im, &vr, &vi);
        pairs.push(EigenPair {
            re,
            im,
            vec_re: vr,
            vec_im: vi,
            residual,
        });
    }
    pairs.sort_by(|a, b| a.re.hypot(a.im).total_cmp(&b.re.hypot(b.im)));
    Ok((pairs, conv))
}
