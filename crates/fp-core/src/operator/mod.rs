//! The split operators of one time step (docs/method.md, "The schemes"), one module each.
//!
//! | stage | module | equation | discretization | stability |
//! |---|---|---|---|---|
//! | 1, 2 | [`advection`] | `p_t + omega p_theta = 0` | periodic TVD: upwind + limited Lax–Wendroff | sub-cycled, `|c| <= cfl` (0.8) |
//! | 3, 4 | [`chang_cooper`] | `p_t = -d_w [ (a - d_w D) p - D d_w p ]` | Chang–Cooper fluxes, implicit Euler, [`thomas`] | unconditional, positive |
//! | (coloured noise) | [`telegraph`] | `tau_c p_tt + p_t = L p` | exact relaxation of the rate toward the FP increment | unconditional |
//! | 5 | [`cross_diffusion`] | `p_t = 2 d_wh d_wk (D34 p)` | explicit central mixed difference | sub-cycled, `2 |D34| dt / (dwh dwk) <= 1` |
//! | `high_order` 5, moving frame | [`lattice_diffusion`] | as 5, any correlation | Selling's lattice decomposition: reduced axis diffusions + off-axis second differences, SSP-RK2 | sub-cycled, `2 dt sum lambda <= 1` |
//! | frame change | [`regrid`] | (projection between grids) | remap through a monotone cubic primitive, third order, positive | none |
//! | `high_order` 1, 2 | [`remap`] | `p_t + omega p_theta = 0` | flux-form semi-Lagrangian, third order, FCT positivity | none (exact shift + fraction) |
//! | `high_order` 3a, 4a | [`drift_advection`] | `p_t + (b p)_w = 0` | kappa = 1/3 upwind-biased, SSP-RK2, FCT positivity | sub-cycled, outflow Courant `<= 0.8` |
//! | `high_order` 3b, 4b | [`diffusion`] | `p_t = (D p_w)_w` | central, theta-method (Crank–Nicolson where positive) | unconditional, positive |
//! | `high_order` 5 | [`cross_diffusion`] | as 5 | reduced axis diffusions + positive diagonal diffusion, SSP-RK2 | sub-cycled, `2 |D34| dt / (dwh dwk) <= 1` |
//!
//! Each kernel works on contiguous blocks laid out "operated axis outer, independent
//! lanes inner", so the inner loops vectorize and every line is processed with the same
//! arithmetic whatever the thread count.

pub mod advection;
pub mod chang_cooper;
pub mod cross_diffusion;
pub mod diffusion;
pub mod drift_advection;
pub mod fct;
pub mod lattice_diffusion;
pub mod limiter;
pub mod regrid;
pub mod remap;
pub mod telegraph;
pub mod thomas;

/// `Some(x)` when every value of `xs` has the bits of `x` (so `0.0` and `-0.0` differ)
/// and `x` is not NaN, `None` otherwise or when `xs` is empty: the kernels' test for a
/// coefficient that is the same at every face (additive noise), which lets them work once
/// per row, block or plane with results bitwise those of the general path.
pub(crate) fn same_value(xs: &[f64]) -> Option<f64> {
    let x0 = *xs.first()?;
    let b0 = x0.to_bits();
    (!x0.is_nan() && xs.iter().fold(true, |u, &x| u & (x.to_bits() == b0))).then_some(x0)
}
