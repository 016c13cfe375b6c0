//! Drift and diffusion sources.
//!
//! The solver sees a model only through the [`Model`] trait: the velocity drift
//! `(a_3, a_4)` (the angle drift is kinematics, `a_1 = omega_h`, `a_2 = omega_k`) and the
//! velocity block of the diffusion matrix `D = 1/2 b b^T`. A model fills the
//! coefficients of one `(omega_h, omega_k)` plane at a time
//! ([`Model::fill_velocity_plane`]), so trigonometry and mass-matrix inverses are computed
//! once per plane rather than streamed from 4D tables. The default implementation
//! evaluates the pointwise methods; fast models override it.
//!
//! | kind | file | use |
//! |---|---|---|
//! | `two_link` | [`two_link`] | thigh–shank swing leg (docs/method.md, "The model") |
//! | `single_link` | [`single_link`] | 1-DOF hip pendulum |
//! | `linear` | [`linear`] | exact-solution test model (docs/method.md, "Exact answers") |
//! | `table` | [`table`] | fields tabulated on the grid (`.npy`/`.npz`) |
//! | `mlp` | [`mlp`] | trained Neural SDE (safetensors + JSON), cached per plane by [`cached`], optionally tabulated on nodes by [`tabulated`] |

pub mod cached;
pub mod factory;
pub mod linear;
pub mod mlp;
pub mod single_link;
pub mod table;
pub mod tabulated;
pub mod two_link;

use crate::grid::{Axis, Grid};

/// Velocity block of the diffusion matrix, `D = 1/2 b b^T` restricted to
/// `(omega_h, omega_k)`. `repr(C)`: three consecutive doubles, so a slice of them can be
/// read as one (the Monte Carlo's four-lane factorization loads four at a time).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct VelDiffusion {
    pub d33: f64,
    pub d34: f64,
    pub d44: f64,
}

/// Coefficients of the velocity stages on one `(omega_h, omega_k)` plane at fixed
/// angles. Layouts are "advected axis outer, lanes inner" so the batched tridiagonal
/// solver reads them directly:
///
/// * `bh[f * nwk + l]`, `dh[..]`: effective drift `a_3 - d D33/d omega_h` and `D33` at
///   `omega_h` face `f` (`0..=nwh`, faces `0` and `nwh` are walls), `omega_k` cell `l`;
/// * `bk[f * nwh + l]`, `dk[..]`: the same for `a_4`, `D44` at `omega_k` face `f`
///   (`0..=nwk`), `omega_h` cell `l`;
/// * `d34[i * nwk + j]`: `D34` at the cell centres.
///
/// Wall entries are never read.
#[derive(Debug, Clone, Default)]
pub struct PlaneCoeffs {
    pub bh: Vec<f64>,
    pub dh: Vec<f64>,
    pub bk: Vec<f64>,
    pub dk: Vec<f64>,
    pub d34: Vec<f64>,
    /// Free scratch space for a model's own per-plane precomputation.
    pub scratch: Vec<f64>,
}

impl PlaneCoeffs {
    /// Buffers sized for `grid`.
    pub fn new(grid: &Grid) -> Self {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        PlaneCoeffs {
            bh: vec![0.0; (nwh + 1) * nwk],
            dh: vec![0.0; (nwh + 1) * nwk],
            bk: vec![0.0; (nwk + 1) * nwh],
            dk: vec![0.0; (nwk + 1) * nwh],
            d34: vec![0.0; nwh * nwk],
            scratch: Vec::new(),
        }
    }
}

/// A drift/diffusion source for the Itô SDE
/// `d theta = omega dt`, `d omega = a(x) dt + b(x) dW` (velocity block only).
pub trait Model: Sync + Send {
    /// Short name for logs and outputs (`"two_link"`).
    fn name(&self) -> &str;

    /// Velocity drift `(a_3, a_4)` at state `x = (theta_h, theta_k, omega_h, omega_k)`,
    /// in rad/s².
    fn accel(&self, x: [f64; 4]) -> [f64; 2];

    /// Velocity diffusion block at `x`, in rad²/s³.
    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion;

    /// [`accel`](Self::accel) at each state of `xs`, into `out` (same length). The
    /// Monte Carlo steps its paths in groups and asks for the drift of a whole group at
    /// once: one dynamic call per group instead of one per path. The default calls
    /// `accel` per state (statically: it is compiled for each implementor); a model whose
    /// evaluation batches better overrides it (`mlp`: one matrix product per layer for
    /// the group). An override must return bitwise what `accel` returns. `xs` and `out`
    /// have the same length.
    fn accel_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        for (o, x) in out.iter_mut().zip(xs) {
            *o = self.accel(*x);
        }
    }

    /// [`diffusion`](Self::diffusion) at each state of `xs`, into `out`; as
    /// [`accel_batch`](Self::accel_batch).
    fn diffusion_batch(&self, xs: &[[f64; 4]], out: &mut [VelDiffusion]) {
        for (o, x) in out.iter_mut().zip(xs) {
            *o = self.diffusion(*x);
        }
    }

    /// [`accel_batch`](Self::accel_batch) into `a` and
    /// [`diffusion_batch`](Self::diffusion_batch) into `d` at the same states, for a
    /// model that shares work between the two (a tabulated model locates each state's
    /// cell once). The default makes the two calls; an override must return bitwise what
    /// they return. `xs`, `a` and `d` have the same length.
    fn accel_diffusion_batch(&self, xs: &[[f64; 4]], a: &mut [[f64; 2]], d: &mut [VelDiffusion]) {
        self.accel_batch(xs, a);
        self.diffusion_batch(xs, d);
    }

    /// `false` when `D` depends on the angles only; then the default plane routine
    /// evaluates it once per plane and the `-dD/d omega` drift correction vanishes.
    fn diffusion_varies_with_velocity(&self) -> bool {
        true
    }

    /// `D` when it does not depend on the state at all (the Monte Carlo then factors it
    /// once instead of per path step); `None` otherwise.
    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        None
    }

    /// The tabulation of an expensive model's fields and its measured error
    /// ([`tabulated`]); `None` for a model evaluated exactly.
    fn tabulation(&self) -> Option<tabulated::TabulationReport> {
        None
    }

    /// Fill the velocity-stage coefficients for angle cell `(ih, ik)`.
    ///
    /// The default evaluates [`accel`](Self::accel) at the face points and, for
    /// velocity-dependent `D`, averages `D` of the two neighbouring centres and forms the
    /// Itô correction `-(D_{j+1} - D_j)/d omega` (flux `F = (a - dD/dw) p - D dp/dw`).
    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        fill_plane_pointwise(self, grid, ih, ik, out)
    }

    /// Fill `out.d34` for angle cell `(ih, ik)` exactly as
    /// [`fill_velocity_plane`](Self::fill_velocity_plane) does; the other arrays may be
    /// left as they are. This is all the paper scheme's velocity stages read once their
    /// Chang–Cooper factorizations are kept. The default fills everything.
    fn fill_cross_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        self.fill_velocity_plane(grid, ih, ik, out)
    }
}

/// States per batched model call of [`fill_plane_pointwise`]: a network's layer
/// activations for this many states stay in the core's L2 cache.
const FILL_BATCH: usize = 256;

/// The face and centre states of one plane, and the model's drift and diffusion there.
type FillBuffers = (Vec<[f64; 4]>, Vec<[f64; 2]>, Vec<VelDiffusion>);

thread_local! {
    /// This thread's [`FillBuffers`] (kept between calls; contents never influence
    /// results).
    static FILL: std::cell::RefCell<FillBuffers> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// The default [`Model::fill_velocity_plane`], usable by implementors that override it
/// only partly. The model is asked for a plane's values through its batched methods
/// ([`Model::accel_batch`], [`Model::diffusion_batch`], in batches of 256
/// states), which return bitwise what the pointwise ones do: a network evaluates a
/// batch as matrix products.
pub fn fill_plane_pointwise<M: Model + ?Sized>(
    m: &M,
    grid: &Grid,
    ih: usize,
    ik: usize,
    out: &mut PlaneCoeffs,
) {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let th = grid.centre(Axis::ThetaH, ih);
    let tk = grid.centre(Axis::ThetaK, ik);
    // Taken out for the call and put back after, so a model that re-enters (a plane
    // fill inside its batch, say through a thread pool) finds fresh buffers.
    let (mut xs, mut acc, mut dc) = FILL.take();
    // `D` at the cell centres, evaluated once per cell (each is read by up to four
    // faces).
    let varies = m.diffusion_varies_with_velocity();
    xs.clear();
    if varies {
        for i in 0..nwh {
            let wh = grid.centre(Axis::OmegaH, i);
            xs.extend((0..nwk).map(|j| [th, tk, wh, grid.centre(Axis::OmegaK, j)]));
        }
    } else {
        xs.push([th, tk, 0.0, 0.0]);
    }
    dc.resize(xs.len(), VelDiffusion::default());
    for (x, d) in xs.chunks(FILL_BATCH).zip(dc.chunks_mut(FILL_BATCH)) {
        m.diffusion_batch(x, d);
    }
    let dcell = |i: usize, j: usize| -> VelDiffusion { dc[if varies { i * nwk + j } else { 0 }] };
    for i in 0..nwh {
        for j in 0..nwk {
            out.d34[i * nwk + j] = dcell(i, j).d34;
        }
    }
    // The drift at the interior faces: `omega_h` faces (`f`, `l`) first, then
    // `omega_k` faces.
    xs.clear();
    for f in 1..nwh {
        let wh = grid.face(Axis::OmegaH, f);
        xs.extend((0..nwk).map(|l| [th, tk, wh, grid.centre(Axis::OmegaK, l)]));
    }
    let n_h = xs.len();
    for f in 1..nwk {
        let wk = grid.face(Axis::OmegaK, f);
        xs.extend((0..nwh).map(|l| [th, tk, grid.centre(Axis::OmegaH, l), wk]));
    }
    acc.resize(xs.len(), [0.0; 2]);
    for (x, a) in xs.chunks(FILL_BATCH).zip(acc.chunks_mut(FILL_BATCH)) {
        m.accel_batch(x, a);
    }
    let dwh = grid.d[2];
    for f in 1..nwh {
        for l in 0..nwk {
            let a = acc[(f - 1) * nwk + l][0];
            let (dm, dp) = (dcell(f - 1, l).d33, dcell(f, l).d33);
            out.bh[f * nwk + l] = a - (dp - dm) / dwh;
            out.dh[f * nwk + l] = 0.5 * (dm + dp);
        }
    }
    let dwk = grid.d[3];
    for f in 1..nwk {
        for l in 0..nwh {
            let a = acc[n_h + (f - 1) * nwh + l][1];
            let (dm, dp) = (dcell(l, f - 1).d44, dcell(l, f).d44);
            out.bk[f * nwh + l] = a - (dp - dm) / dwk;
            out.dk[f * nwh + l] = 0.5 * (dm + dp);
        }
    }
    FILL.set((xs, acc, dc));
}

/// The first angle plane `(i_theta_h, i_theta_k)` of `grid` on which `model`'s velocity
/// coefficients ([`Model::fill_velocity_plane`]: drift and diffusion at the faces) are
/// not all finite, or `None`. The solver runs it once per grid it steps on: a limited
/// or upwinded stage can turn a NaN coefficient into a zero flux, so the density alone
/// would not show it.
pub fn first_non_finite_plane(model: &dyn Model, grid: &Grid) -> Option<[usize; 2]> {
    use rayon::prelude::*;
    let nk = grid.n[1];
    (0..grid.n[0] * nk)
        .into_par_iter()
        .map_init(
            || PlaneCoeffs::new(grid),
            |c, ip| {
                model.fill_velocity_plane(grid, ip / nk, ip % nk, c);
                // An OR of per-value tests without early exit vectorizes.
                let bad = |v: &[f64]| v.iter().fold(false, |b, x| b | !x.is_finite());
                (bad(&c.bh) | bad(&c.dh) | bad(&c.bk) | bad(&c.dk) | bad(&c.d34)).then_some(ip)
            },
        )
        .flatten()
        .min()
        .map(|ip| [ip / nk, ip % nk])
}
