//! A generator stored by its diagonals, for the many transposed products of the backward
//! Kolmogorov solve ([`crate::risk`]; docs/method.md, "Backward Kolmogorov risk").
//!
//! A generator assembled on a grid ([`Generator`]) has entries only at a few offsets
//! `row - col`: a cell's neighbours along each axis, which in C order are fixed
//! strides. Stored by diagonal, with one value per column on each, its products need
//! no index arrays. Half the bytes stream per entry, and the loops are contiguous, so
//! they vectorize. The compressed-column form streams a value and an index per entry and
//! gathers the vector through the index.
//!
//! [`Diagonals::matvec_transpose`] gives the bits of [`Generator::matvec_transpose`] for
//! a finite `x`. Both add each column's entries in ascending row order, each product
//! rounded once (no fused multiply-add), to a sum that starts at `+0`. A column without
//! an entry on one of the diagonals holds a zero there, which adds a zero product. Such
//! a product leaves the sum as it is: a nonzero sum does not change, and a zero sum
//! stays `+0` (a sum started at `+0` is never `-0` under round-to-nearest).
//! Rows beyond the matrix are not visited at all.

use rayon::prelude::*;

use super::Generator;

/// Most diagonals a generator may have to be stored this way: the velocity generator's
/// nine-point stencil, a Lax–Wendroff step's three (five on a periodic axis).
pub const MAX_DIAGONALS: usize = 16;

/// Columns per task of a product: the task's sums (16 KiB) stay in L1 while the
/// diagonals stream past them.
const CHUNK: usize = 2048;

/// A square matrix by its diagonals: `val[d][c]` is the entry at row `c + offsets[d]`,
/// column `c` (zero where the generator has none), the offsets ascending.
#[derive(Debug, Clone)]
pub struct Diagonals {
    pub n: usize,
    pub offsets: Vec<isize>,
    pub val: Vec<Vec<f64>>,
}

impl Diagonals {
    /// `g` by its diagonals, or `None` when it has more than [`MAX_DIAGONALS`] of them.
    pub fn from_generator(g: &Generator) -> Option<Diagonals> {
        let n = g.n;
        let offset = |k: usize, c: usize| g.row_idx[k] as isize - c as isize;
        let mut offsets: Vec<isize> = Vec::new();
        for c in 0..n {
            for k in g.col_ptr[c]..g.col_ptr[c + 1] {
                let o = offset(k, c);
                if let Err(at) = offsets.binary_search(&o) {
                    if offsets.len() == MAX_DIAGONALS {
                        return None;
                    }
                    offsets.insert(at, o);
                }
            }
        }
        let mut val = vec![vec![0.0; n]; offsets.len()];
        for c in 0..n {
            for k in g.col_ptr[c]..g.col_ptr[c + 1] {
                let d = offsets
                    .binary_search(&offset(k, c))
                    .expect("every offset was collected");
                val[d][c] = g.val[k];
            }
        }
        Some(Diagonals { n, offsets, val })
    }

    /// `y = A^T x`: `y[c] = sum_d val[d][c] x[c + offsets[d]]`, the diagonals in
    /// ascending order, over the rows inside the matrix; for a finite `x` bitwise
    /// [`Generator::matvec_transpose`] of the generator it was made from. Each `y[c]`
    /// is one column's sum in a fixed order, so the result does not depend on the
    /// number of threads.
    ///
    /// # Panics
    /// If `x` or `y` is not `n` long.
    pub fn matvec_transpose(&self, x: &[f64], y: &mut [f64]) {
        let n = self.n;
        assert!(
            x.len() == n && y.len() == n,
            "diagonal product: vector lengths"
        );
        y.par_chunks_mut(CHUNK).enumerate().for_each(|(t, yc)| {
            let c0 = t * CHUNK;
            yc.fill(0.0);
            for (v, &off) in self.val.iter().zip(&self.offsets) {
                // Columns `c` of this chunk whose row `c + off` lies in `0..n`.
                let lo = c0.max(off.min(0).unsigned_abs());
                let hi = (c0 + yc.len()).min(n.saturating_sub(off.max(0).unsigned_abs()));
                if lo >= hi {
                    continue;
                }
                let xs = &x[lo.wrapping_add_signed(off)..hi.wrapping_add_signed(off)];
                for ((s, &a), &b) in yc[lo - c0..hi - c0].iter_mut().zip(&v[lo..hi]).zip(xs) {
                    *s += a * b;
                }
            }
        });
    }
}

/// A generator's transposed product `y = A^T x` in the faster of the two forms: by its
/// diagonals where it has at most [`MAX_DIAGONALS`], otherwise by its compressed
/// columns. Both give the same bits for a finite `x`.
#[derive(Debug)]
pub enum Transposed<'a> {
    Diagonals(Diagonals),
    Columns(&'a Generator),
}

impl<'a> Transposed<'a> {
    /// `g`'s transposed product, converted to diagonals where it can be.
    pub fn of(g: &'a Generator) -> Self {
        match Diagonals::from_generator(g) {
            Some(d) => Transposed::Diagonals(d),
            None => Transposed::Columns(g),
        }
    }

    /// `y = A^T x`.
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        match self {
            Transposed::Diagonals(d) => d.matvec_transpose(x, y),
            Transposed::Columns(g) => g.matvec_transpose(x, y),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Diagonals, Generator, Transposed};

    /// A matrix with entries on a few diagonals, some missing on some columns, rows
    /// cut at both edges, a duplicate summed and a stored zero, against the
    /// compressed-column product: bitwise, for vectors with zeros, `-0.0` and values
    /// of mixed signs and magnitudes, at a length that leaves a partial last chunk.
    #[test]
    fn diagonal_product_is_the_compressed_one_bitwise() {
        let n = 2 * super::CHUNK + 37;
        let offs = [-300isize, -1, 0, 1, 5, 300];
        let mut trip = Vec::new();
        for c in 0..n {
            for (d, &o) in offs.iter().enumerate() {
                let r = c as isize + o;
                // Some columns skip some diagonals.
                if r < 0 || r >= n as isize || (c * 7 + d) % 5 == 0 {
                    continue;
                }
                let v = ((c * 31 + d * 17) as f64 * 0.37).sin() * 10f64.powi((d as i32) - 3);
                trip.push((r as usize, c, v));
            }
        }
        // A duplicate of an entry, and a stored zero where column 400 has no entry on
        // the -300 diagonal ((400 * 7 + 0) % 5 == 0 skipped it).
        trip.push((3, 3, 0.25));
        trip.push((100, 400, 0.0));
        let g = Generator::from_triplets(n, trip);
        let stored = (g.col_ptr[400]..g.col_ptr[401]).find(|&k| g.row_idx[k] == 100);
        assert_eq!(
            stored.map(|k| g.val[k]),
            Some(0.0),
            "the stored zero is kept"
        );
        let d = Diagonals::from_generator(&g).expect("six diagonals");
        assert_eq!(d.offsets, offs);
        assert!(matches!(Transposed::of(&g), Transposed::Diagonals(_)));
        let x: Vec<f64> = (0..n)
            .map(|i| match i % 11 {
                0 => 0.0,
                1 => -0.0,
                _ => ((i as f64) * 1.3).cos() * 10f64.powi((i % 7) as i32 - 3),
            })
            .collect();
        let (mut want, mut got) = (vec![1.0; n], vec![2.0; n]);
        g.matvec_transpose(&x, &mut want);
        d.matvec_transpose(&x, &mut got);
        for c in 0..n {
            assert_eq!(got[c].to_bits(), want[c].to_bits(), "column {c}");
        }
    }

    /// More diagonals than the form takes: `None`, and the transposed product keeps
    /// the compressed columns.
    #[test]
    fn too_many_diagonals_are_refused() {
        let n = 64;
        let trip = (0..n)
            .flat_map(|c| (0..n).step_by(3).map(move |r| (r, c, 1.0)))
            .collect();
        let g = Generator::from_triplets(n, trip);
        assert!(Diagonals::from_generator(&g).is_none());
        assert!(matches!(Transposed::of(&g), Transposed::Columns(_)));
    }
}
