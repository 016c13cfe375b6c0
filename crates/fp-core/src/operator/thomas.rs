//! Batched Thomas algorithm (tridiagonal LU without pivoting).
//!
//! **Equation.** For each lane `l`, `sub_j x_{j-1} + diag_j x_j + sup_j x_{j+1} = rhs_j`,
//! `j = 0..n`, with `sub_0` and `sup_{n-1}` ignored.
//!
//! **Layout.** Row `j` of lane `l` is at `j * nb + l`: the `nb` lanes are contiguous, so
//! the forward and backward sweeps are vector loops over lanes, and each lane is solved
//! with exactly the arithmetic of a scalar solve.
//!
//! **Stability.** Without pivoting the algorithm is stable for matrices that are
//! diagonally dominant by rows or by columns, which the implicit Chang–Cooper matrices are
//! (an M-matrix with unit column sums). Reference: G. H. Golub, C. F. Van Loan,
//! *Matrix Computations*, 4th ed., §4.3; N. J. Higham, *Accuracy and Stability of Numerical
//! Algorithms*, 2nd ed., §9.6.

/// Solve `nb` independent tridiagonal systems of size `n` in place: `rhs` becomes `x`.
/// `work` must hold at least `n * nb` values. The coefficient arrays are not modified.
///
/// # Panics
/// If a slice is shorter than `n * nb`.
#[track_caller]
pub fn solve_tridiagonal_batched(
    sub: &[f64],
    diag: &[f64],
    sup: &[f64],
    rhs: &mut [f64],
    n: usize,
    nb: usize,
    work: &mut [f64],
) {
    let len = n * nb;
    assert!(sub.len() >= len && diag.len() >= len && sup.len() >= len && rhs.len() >= len);
    assert!(work.len() >= len, "thomas: work buffer too small");
    if n == 0 {
        return;
    }
    // Forward sweep: c'_j = sup_j / m_j, d'_j = (rhs_j - sub_j d'_{j-1}) / m_j,
    // m_j = diag_j - sub_j c'_{j-1}.
    {
        let (w0, r0) = (&mut work[..nb], &mut rhs[..nb]);
        for l in 0..nb {
            let inv = 1.0 / diag[l];
            w0[l] = sup[l] * inv;
            r0[l] *= inv;
        }
    }
    for j in 1..n {
        let (wprev, wcur) = work[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        let (rprev, rcur) = rhs[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        let s = &sub[j * nb..(j + 1) * nb];
        let d = &diag[j * nb..(j + 1) * nb];
        let u = &sup[j * nb..(j + 1) * nb];
        for l in 0..nb {
            let inv = 1.0 / (d[l] - s[l] * wprev[l]);
            wcur[l] = u[l] * inv;
            rcur[l] = (rcur[l] - s[l] * rprev[l]) * inv;
        }
    }
    // Back substitution: x_j = d'_j - c'_j x_{j+1}.
    for j in (0..n - 1).rev() {
        let (rcur, rnext) = rhs[j * nb..(j + 2) * nb].split_at_mut(nb);
        let w = &work[j * nb..(j + 1) * nb];
        for l in 0..nb {
            rcur[l] -= w[l] * rnext[l];
        }
    }
}
