//! One time step of the directional splitting (docs/method.md, "The schemes"), organised in
//! two cache-sized passes over the density.
//!
//! **Lie–Trotter** (the paper's scheme), one step `dt`:
//!
//! 1. advect along `theta_h` with speed `omega_h` ([`advection`]), sub-cycled per line;
//! 2. advect along `theta_k` with speed `omega_k`, the same way;
//! 3. Chang–Cooper implicit drift–diffusion along `omega_h` ([`chang_cooper`]);
//! 4. the same along `omega_k`;
//! 5. explicit cross diffusion `D34` ([`cross_diffusion`]), sub-cycled;
//! 6. renormalize to unit mass.
//!
//! **Strang** (`splitting = "strang"`): stages 1–4 for `dt/2`, stage 5 for `dt`, stages
//! 4–1 for `dt/2`, then 6. Between two steps whose density nobody reads, stages 2–1 of
//! the first and 1–2 of the second are one angle pass of `dt` (docs/method.md, "Joined
//! half steps").
//!
//! **Passes.** Stages 1–2 only move mass within `(theta_h, theta_k)` planes at fixed
//! velocities; stages 3–5 only within `(omega_h, omega_k)` planes at fixed angles. The
//! density is stored in 4D tiles ([`crate::layout`]), so both passes read whole,
//! contiguous tiles: the *angle pass* takes all tiles of one velocity block (the
//! `theta_h x theta_k` planes of up to 16 velocity cells, a few hundred KiB), runs stages
//! 1–2 on them in cache with every line vectorized over the block's lanes, and writes
//! them back; the *velocity pass* takes all tiles of one angle block and runs stages 3–5
//! on each of its velocity planes, with coefficients computed per plane by the model. A
//! Lie step therefore reads and writes the density twice (32 bytes per cell).
//! Renormalization (stage 6) is folded into the next read of the density: the factor
//! `1/M` is applied while the angle pass copies the tiles in.
//!
//! Every line is processed with the same arithmetic regardless of which thread runs it,
//! and every sum is taken in a fixed order (per tile or plane, then over tiles or planes
//! in index order), so a step is bitwise identical on any number of threads.
//!
//! [`advection`]: crate::operator::advection
//! [`chang_cooper`]: crate::operator::chang_cooper
//! [`cross_diffusion`]: crate::operator::cross_diffusion

mod angle;
mod high_order;
mod paper;
mod velocity;

pub use angle::{angle_pass, angle_substeps, AngleOrder};
pub use velocity::velocity_pass;
pub(crate) use velocity::{velocity_pass_with, VelocityFactors};

use crate::grid::Grid;
use crate::layout::Blocking;
use crate::model::{Model, PlaneCoeffs};
use crate::operator::chang_cooper::ChangCooperWork;
use crate::operator::cross_diffusion::CrossSplit;
use crate::operator::diffusion::DiffusionWork;
use crate::operator::drift_advection::DriftWork;
use crate::operator::lattice_diffusion::LatticeSplit;
use crate::operator::limiter::Limiter;

/// Which discretization the stages use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// The paper's scheme (docs/method.md, "The schemes"), reproducible: TVD advection
    /// sub-cycled along the angles, Chang–Cooper implicit Euler along the velocities,
    /// explicit central cross term. Cell values are point values of the density.
    #[default]
    Paper,
    /// Higher accuracy per cost, still conservative and positive: third-order
    /// flux-form semi-Lagrangian remap along the angles ([`remap`]); along each velocity
    /// the drift by third-order upwind-biased advection with SSP-RK2 ([`drift_advection`])
    /// and the diffusion by implicit central differences, Crank–Nicolson where positive
    /// ([`diffusion`]); the cross term split into reduced axis diffusions plus a positive
    /// diagonal diffusion ([`split_cross_diffusion`](crate::operator::cross_diffusion::split_cross_diffusion)); Strang splitting by default. Cell
    /// values are cell averages (initial condition and moments are taken consistently).
    ///
    /// Positivity holds exactly when `|D34| <= D33 dwk/dwh` and `|D34| <= D44 dwh/dwk` at
    /// every cell (otherwise the excess goes through the central mixed difference and
    /// negative values are reported, as for the paper scheme); every other stage is
    /// positive for any `dt`.
    ///
    /// Why these: the paper's error is dominated by Chang–Cooper's upwinding at cell
    /// Péclet numbers of several units and by limiter clipping at the density's peak
    /// (measured: README, "Accuracy"). Separating drift from diffusion removes the first; a remap is
    /// exact in time for the constant-per-line angle speed, needs no sub-cycling, and its
    /// positivity-only (FCT) limiter leaves smooth peaks alone, which removes the second.
    /// This is the combination used by transport codes in atmospheric modelling (Lin–Rood
    /// FFSL) and kinetic plasma codes (positivity-limited semi-Lagrangian Vlasov solvers).
    ///
    /// [`remap`]: crate::operator::remap
    /// [`drift_advection`]: crate::operator::drift_advection
    /// [`diffusion`]: crate::operator::diffusion
    HighOrder,
}

impl Scheme {
    /// Whether the density's cell values are cell averages (else point values).
    pub fn cell_averages(self) -> bool {
        self == Scheme::HighOrder
    }

    /// Whether the drift–diffusion stages are fixed linear solves whose factorizations
    /// can be kept between steps on a fixed grid (the paper's Chang–Cooper stages); with
    /// them kept, the stages read only the coefficients' `d34`
    /// ([`Model::fill_cross_plane`]).
    pub const fn keeps_factorizations(self) -> bool {
        matches!(self, Scheme::Paper)
    }

    /// Order in the cell size the scheme is built for on smooth solutions: `paper` 1 (its
    /// limiter at extrema and Chang–Cooper's upwinding at large Peclet numbers),
    /// `high_order` 2 (third-order transport, second-order diffusion and cross term).
    pub const fn space_order(self) -> f64 {
        match self {
            Scheme::Paper => 1.0,
            Scheme::HighOrder => 2.0,
        }
    }
}

impl Splitting {
    /// Order in the time step: Lie 1, Strang 2 (smooth problems).
    pub const fn time_order(self) -> f64 {
        match self {
            Splitting::Lie => 1.0,
            Splitting::Strang => 2.0,
        }
    }
}

/// Operator-splitting order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Splitting {
    /// Lie–Trotter, first order (the paper).
    #[default]
    Lie,
    /// Strang, symmetric: second order in `dt` for smooth problems.
    Strang,
}

/// How `high_order` discretizes the correlated part of the velocity diffusion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CrossScheme {
    /// Reduced axis diffusions plus the nearest cell diagonal
    /// ([`split_cross_diffusion`](crate::operator::cross_diffusion::split_cross_diffusion)); positive when the cell aspect ratio suits the
    /// correlation.
    #[default]
    Diagonal,
    /// Selling's lattice decomposition ([`crate::operator::lattice_diffusion`]):
    /// positive for any correlation where one stencil fits the plane. Used on moving
    /// frames, whose cell aspect ratio follows the density rather than the noise.
    Lattice,
}

/// Parameters of the splitting scheme.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchemeParams {
    pub scheme: Scheme,
    pub splitting: Splitting,
    /// Largest Courant number of an advection sub-step (paper: 0.8).
    pub cfl_max: f64,
    pub limiter: Limiter,
    /// Cross-term discretization of `high_order` (ignored by `paper`).
    pub cross: CrossScheme,
}

impl Default for SchemeParams {
    fn default() -> Self {
        SchemeParams {
            scheme: Scheme::Paper,
            splitting: Splitting::Lie,
            cfl_max: 0.8,
            limiter: Limiter::VanLeer,
            cross: CrossScheme::Diagonal,
        }
    }
}

/// Statistics of an angle pass.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AnglePassInfo {
    /// `sum p dV` entering the pass (after the pending renormalization).
    pub mass_in: f64,
    /// `sum p dV` leaving the pass.
    pub mass_out: f64,
    /// Largest sub-step Courant number.
    pub max_courant: f64,
    /// Largest number of advection sub-steps on a line (either angle).
    pub max_substeps: usize,
    /// Mass (`sum p dV`) that left through the window edges: `theta_h` lower, upper,
    /// `theta_k` lower, upper (zero on periodic axes).
    pub exit: [f64; 4],
}

/// Statistics of a velocity pass.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VelocityPassInfo {
    /// `sum p dV` after the Chang–Cooper stages (before cross diffusion).
    pub mass_after_drift_diffusion: f64,
    /// `sum p dV` leaving the pass (before renormalization).
    pub mass_out: f64,
    /// Smallest density value leaving the pass.
    pub min_p: f64,
    /// `sum max(-p, 0) dV` leaving the pass: the mass of the negative values whose
    /// smallest is `min_p` (zero exactly when `min_p >= 0`).
    pub negative_mass: f64,
    /// The first cell `(i_theta_h, i_theta_k, i_omega_h, i_omega_k)` (in block order)
    /// holding a non-finite value after the pass.
    pub non_finite: Option<[usize; 4]>,
    /// Mass in the outermost cells of either velocity axis (a domain-too-small alarm).
    pub wall_mass: f64,
    /// Largest number of cross-diffusion sub-steps on a plane.
    pub cross_substeps: usize,
    /// Largest number of drift-advection sub-steps on a line (`high_order`).
    pub drift_substeps: usize,
    /// Cells where the positive cross-diffusion splitting did not apply (`high_order`;
    /// summed over planes and stages).
    pub cross_positivity_violations: usize,
}

impl SchemeParams {
    /// The stages of `self.scheme`.
    pub(crate) fn stages(&self) -> Box<dyn Stages> {
        match self.scheme {
            Scheme::Paper => Box::new(paper::Paper {
                cfl_max: self.cfl_max,
                limiter: self.limiter,
            }),
            Scheme::HighOrder => Box::new(high_order::HighOrder { cross: self.cross }),
        }
    }
}

/// The stages of one discretization, behind which the passes and the splitting
/// composition are written once: how one line of the angle pass is advected, and stages
/// 3–5 on one velocity plane. Implemented by [`paper::Paper`] and
/// [`high_order::HighOrder`].
pub(crate) trait Stages: Sync {
    /// Sub-steps the angle advection takes at Courant number `c`.
    fn angle_substeps(&self, c: f64) -> usize;

    /// Advect `rows` (`n` cells x `nb` lanes, cell-major) along its outer axis with the
    /// per-lane Courant numbers `c`; returns the sub-step count and the mass that left
    /// through the lower and upper edges (non-periodic axes).
    fn advect_line(
        &self,
        rows: &mut [f64],
        n: usize,
        nb: usize,
        c: &[f64],
        periodic: bool,
        wk: &mut angle::AngleWork,
    ) -> (usize, [f64; 2]);

    /// Stages 3–5 on one velocity plane (`nwh x nwk`, C order): drift–diffusion along
    /// `omega_h` then `omega_k` for `dt_dd`, the cross term for `dt_cross`, and with
    /// `symmetric` the drift–diffusion stages again in reverse order. `lu`: this plane's
    /// kept factorizations, for a scheme whose drift–diffusion is a fixed linear solve
    /// (the paper's; others are given `None`).
    #[allow(clippy::too_many_arguments)]
    fn velocity_plane(
        &self,
        grid: &Grid,
        coeffs: &mut PlaneCoeffs,
        plane: &mut [f64],
        dt_dd: f64,
        dt_cross: f64,
        symmetric: bool,
        lu: Option<PlaneLu>,
        wk: &mut PlaneScratch,
    ) -> PlaneStats;
}

/// One velocity plane's Chang–Cooper matrices along `omega_h` and `omega_k` (their face
/// weights, [`chang_cooper_matrix`](crate::operator::chang_cooper::chang_cooper_matrix)), kept by
/// [`VelocityFactors`]; `ready` when they hold the factorizations of this plane's
/// coefficients and step, else they are computed into it first.
pub(crate) struct PlaneLu<'a> {
    pub h: &'a mut [f64],
    pub k: &'a mut [f64],
    pub ready: bool,
    /// Whether all lanes of the `omega_h` (`[0]`) and the `omega_k` (`[1]`) matrix have
    /// the same weights
    /// ([`lanes_share_weights`](crate::operator::chang_cooper::lanes_share_weights)):
    /// found by the pass that computes them (into the full `h`, `k`), after which
    /// [`VelocityFactors`] keeps such a matrix as one lane's weights, which `h` or `k`
    /// then is.
    pub shared: &'a mut [bool; 2],
}

/// Per-thread scratch of the velocity stages (both schemes).
#[derive(Default)]
pub(crate) struct PlaneScratch {
    cc: ChangCooperWork,
    trans: Vec<f64>,
    q: Vec<f64>,
    drift: DriftWork,
    diff: DiffusionWork,
    split: CrossSplit,
    lattice: LatticeSplit,
}

/// What the velocity stages of one plane report.
pub(crate) struct PlaneStats {
    pub mass_after_drift_diffusion: f64,
    pub cross_substeps: usize,
    pub drift_substeps: usize,
    pub violations: usize,
}

/// One splitting step `dt` of the density `p` (blocked layout), after multiplying it by
/// `scale` (the pending renormalization), leaving it unnormalized.
///
/// **Lie**: angle pass `dt`, velocity pass `dt`. **Strang**: angle pass `dt/2`
/// (`theta_h`, `theta_k`), velocity pass (drift–diffusion `dt/2`, cross `dt`,
/// drift–diffusion `dt/2` in reverse), angle pass `dt/2` in reverse. The solver and the
/// spectral propagator both step through this one composition.
///
/// Returns the angle record (the second Strang angle pass folded in: its exits, its
/// Courant numbers, its change of mass) and the velocity record (`mass_out` = the mass
/// after the whole step).
pub fn split_step(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt: f64,
    scale: f64,
    params: &SchemeParams,
) -> (AnglePassInfo, VelocityPassInfo) {
    split_step_with(
        grid,
        blk,
        model,
        p,
        dt,
        scale,
        params,
        None,
        Joins::default(),
    )
}

/// How a Strang step meets the steps beside it (docs/method.md, "Joined half steps").
///
/// Between two Strang steps the trailing angle half step of the first (`theta_k`, then
/// `theta_h`, each for `dt/2`) meets the leading one of the second (`theta_h`, then
/// `theta_k`). The two angle advections act on different axes at fixed velocities, so
/// as operators on the density they commute (exactly for the linear transport; the
/// positivity limiter, where it acts, breaks this at the level of its correction), and
/// the two half steps are one angle pass of `dt`. A run that does not look at the
/// density between two steps therefore takes one angle pass per step instead of two.
/// The default joins nothing: [`split_step`] is one whole Strang step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Joins {
    /// The previous step left its trailing angle half step to this one: the leading
    /// angle pass takes `dt` (that half and this step's own).
    pub owed: bool,
    /// Leave this step's trailing angle half step to the next step (or to
    /// [`finish_strang`], which completes the step).
    pub defer: bool,
}

/// [`split_step`], with the velocity pass's factorizations kept in `factors` when given
/// (bitwise the same result), and the Strang step's angle half steps joined to the
/// neighbouring steps' as `joins` says (ignored by Lie, whose step has one angle pass).
#[allow(clippy::too_many_arguments)]
pub(crate) fn split_step_with(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt: f64,
    scale: f64,
    params: &SchemeParams,
    factors: Option<&mut VelocityFactors>,
    joins: Joins,
) -> (AnglePassInfo, VelocityPassInfo) {
    match params.splitting {
        Splitting::Lie => {
            let a = angle_pass(grid, blk, p, dt, AngleOrder::Forward, scale, params);
            let v = velocity_pass_with(grid, blk, model, p, dt, dt, false, params, factors);
            (a, v)
        }
        Splitting::Strang => {
            let h = 0.5 * dt;
            let lead = if joins.owed { dt } else { h };
            let mut a = angle_pass(grid, blk, p, lead, AngleOrder::Forward, scale, params);
            let mut v = velocity_pass_with(grid, blk, model, p, h, dt, true, params, factors);
            if !joins.defer {
                finish_strang(grid, blk, p, dt, params, &mut a, &mut v);
            }
            (a, v)
        }
    }
}

/// The trailing angle half step of a Strang step (`theta_k`, then `theta_h`, for `dt/2`)
/// after its velocity pass, folded into the step's records `a` (the leading angle pass:
/// its exits, Courant numbers and change of mass) and `v` (`mass_out` = the mass after
/// the whole step). [`split_step_with`] ends a whole step with it, and the solver a step
/// that left it owed (docs/method.md, "Joined half steps").
pub(crate) fn finish_strang(
    grid: &Grid,
    blk: &Blocking,
    p: &mut [f64],
    dt: f64,
    params: &SchemeParams,
    a: &mut AnglePassInfo,
    v: &mut VelocityPassInfo,
) {
    let a2 = angle_pass(grid, blk, p, 0.5 * dt, AngleOrder::Reverse, 1.0, params);
    a.mass_out += a2.mass_out - a2.mass_in;
    a.max_courant = a.max_courant.max(a2.max_courant);
    a.max_substeps = a.max_substeps.max(a2.max_substeps);
    for (x, y) in a.exit.iter_mut().zip(a2.exit) {
        *x += y;
    }
    v.mass_out = a2.mass_out;
}
