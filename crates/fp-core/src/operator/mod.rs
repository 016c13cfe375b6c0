//! The split operators of one time step (DESIGN §5), one module each.
//!
//! | stage | module | equation | discretization | stability |
//! |---|---|---|---|---|
//! | 1, 2 | [`advection`] | `p_t + omega p_theta = 0` | periodic TVD: upwind + limited Lax–Wendroff | sub-cycled, `|c| <= cfl` (0.8) |
//! | 3, 4 | [`chang_cooper`] | `p_t = -d_w [ (a - d_w D) p - D d_w p ]` | Chang–Cooper fluxes, implicit Euler, [`thomas`] | unconditional, positive |
//! | (coloured noise) | [`telegraph`] | `tau_c p_tt + p_t = L p` | exact relaxation of the rate toward the FP increment | unconditional |
//! | 5 | [`cross_diffusion`] | `p_t = 2 d_wh d_wk (D34 p)` | explicit central mixed difference | sub-cycled, `2 |D34| dt / (dwh dwk) <= 1` |
//!
//! Each kernel works on contiguous blocks laid out "operated axis outer, independent
//! lanes inner", so the inner loops vectorize and every line is processed with the same
//! arithmetic whatever the thread count.

pub mod advection;
pub mod chang_cooper;
pub mod cross_diffusion;
pub mod limiter;
pub mod telegraph;
pub mod thomas;
