//! Trained Neural SDE (`model.kind = "mlp"`): the two-link pendulum prior plus a learned
//! multilayer-perceptron correction of the accelerations, and a learned positive-definite
//! velocity diffusion, evaluated natively from exported weights.
//!
//! **Fields.** Inputs `x = (theta_h, theta_k, omega_h, omega_k, u)` are standardized,
//! `z_i = (x_i - mean_i) / std_i`. Both networks are dense `tanh` MLPs
//! (`h_{l+1} = tanh(W_l h_l + b_l)`, linear last layer), weights as PyTorch's
//! `nn.Linear` stores them (`W` is `out x in`). The model is
//!
//! ```text
//! a(x)   = a_prior(x; u) + g(z) * s_a ⊙ N_a(z)                 (velocity drift)
//! g(z)   = exp(-1/2 sum_i max(0, |z_i| - r)^2)                 (data gate)
//! B(x)   = diag(c) s_b [[softplus(n0), 0], [n1, softplus(n2)]],  (n0, n1, n2) = N_b(z)
//! D(x)   = 1/2 B B^T                                           (velocity diffusion)
//! ```
//!
//! so the correction fades to zero outside the box of `r` standard deviations of the
//! training inputs and the drift reverts to the pendulum there (the paper's Fig. 2
//! argument), and `D` is symmetric positive definite by construction (a Cholesky factor
//! with positive diagonal). `a_prior` is [`TwoLinkModel::accel`] with the prior's
//! parameters and the valve `u`.
//!
//! `c = (c_h, c_k)` (`diffusion_gain`, default `(1, 1)`) rescales the noise of each joint
//! without retraining: the trainer sets it from the noise fit on the measured angles
//! (docs/identification.md), which corrects what a one-step likelihood cannot see
//! (smoothed velocities, correlated noise).
//!
//! **Files.** Weights in a safetensors file (F64 or F32 tensors), and a JSON description
//! beside it (same stem, `.json`) naming the layers, the normalization, the scales, the
//! gate radius and the prior. Both are written by `fpgait train` (Python,
//! `fpgait.neural_sde.export`); the reader validates every shape and value and names the
//! tensor or key at fault.
//!
//! **Cost.** One evaluation is a few thousand multiply-adds, so the solver evaluates the
//! fields once per velocity plane, on first use ([`super::cached::CachedModel`]), not per
//! step. The Monte Carlo evaluates them per path step, for a group of paths at a time
//! ([`Model::accel_batch`], [`Mlp::forward_batch`]): each layer is a matrix product over
//! tiles of 4 outputs x 8 paths whose accumulators stay in registers. One-state
//! evaluations accumulate wide layers along the columns of `W^T` (vectorized across
//! outputs). Both sum each output in the same order, so they agree bitwise. `tanh` is
//! the branch-free [`crate::special::tanh`] (within 2.5 `eps |tanh|` of the C
//! library's), applied to a layer's activations in stages
//! ([`crate::special::tanh_in_place`]), so they vectorize and do not wait on latency.
//! Reference: P. Kidger et al., *Neural SDEs as infinite-dimensional GANs*, ICML
//! 2021 (the drift/diffusion-network parameterization), and the paper's §2.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::two_link::TwoLinkModel;
use super::{Model, VelDiffusion};
use crate::error::{FpError, Result};

/// Format tag of the JSON description.
pub const FORMAT: &str = "fpgait-neural-sde";

thread_local! {
    /// This thread's activations: two ping-pong layer buffers, then (batches only) the
    /// path-major inputs and one path's outputs.
    static SCRATCH: std::cell::RefCell<[Vec<f64>; 4]> =
        const { std::cell::RefCell::new([Vec::new(), Vec::new(), Vec::new(), Vec::new()]) };
}

/// One dense layer, `y = W x + b`, `W` row-major `out x in`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub n_in: usize,
    pub n_out: usize,
    pub w: Vec<f64>,
    pub b: Vec<f64>,
    /// `W^T` (row-major `in x out`), what [`Mlp::forward`] reads for layers of 8 or more
    /// outputs: it accumulates all outputs at once along contiguous columns, so the
    /// multiply-adds vectorize across the outputs while each output's sum keeps the order
    /// `b + w_0 x_0 + w_1 x_1 + ...`.
    wt: Vec<f64>,
}

impl Dense {
    /// A layer from PyTorch's `nn.Linear` layout (`w` row-major `n_out x n_in`).
    pub fn new(n_in: usize, n_out: usize, w: Vec<f64>, b: Vec<f64>) -> Self {
        assert_eq!(w.len(), n_in * n_out, "Dense::new: weight shape");
        assert_eq!(b.len(), n_out, "Dense::new: bias shape");
        let mut wt = vec![0.0; w.len()];
        for o in 0..n_out {
            for i in 0..n_in {
                wt[i * n_out + o] = w[o * n_in + i];
            }
        }
        Dense {
            n_in,
            n_out,
            w,
            b,
            wt,
        }
    }
}

/// A `tanh` MLP: `tanh` after every layer but the last.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

impl Mlp {
    /// A network of layer `sizes` whose weights and biases come from a fixed linear
    /// congruential sequence started at `seed`, uniform in `[-scale, scale)`: for tests
    /// and benchmarks, where the cost and the arithmetic matter and the values do not.
    pub fn pseudo_random(sizes: &[usize], seed: u64, scale: f64) -> Self {
        let mut state = seed;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            scale * (2.0 * ((state >> 11) as f64 / (1u64 << 53) as f64) - 1.0)
        };
        let layers = sizes
            .windows(2)
            .map(|s| {
                let w = (0..s[0] * s[1]).map(|_| next()).collect();
                let b = (0..s[1]).map(|_| next()).collect();
                Dense::new(s[0], s[1], w, b)
            })
            .collect();
        Mlp { layers }
    }

    /// Number of inputs.
    pub fn n_in(&self) -> usize {
        self.layers[0].n_in
    }

    /// Number of outputs.
    pub fn n_out(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out)
    }

    /// Evaluate at `z` into `out` (length [`n_out`](Self::n_out)), with this thread's
    /// scratch buffers (no allocation once they have grown to the widest layer).
    pub fn forward(&self, z: &[f64], out: &mut [f64]) {
        SCRATCH.with_borrow_mut(|buf| {
            let (layers, _) = buf.split_first_chunk_mut::<2>().expect("four buffers");
            self.forward_with(z, out, layers)
        });
    }

    /// [`forward`](Self::forward) with caller-owned scratch.
    pub fn forward_with(&self, z: &[f64], out: &mut [f64], buf: &mut [Vec<f64>; 2]) {
        let last = self.layers.len() - 1;
        buf[0].clear();
        buf[0].extend_from_slice(z);
        for (l, layer) in self.layers.iter().enumerate() {
            let [src, dst] = buf;
            dst.clear();
            if layer.n_out >= 8 {
                dst.extend_from_slice(&layer.b);
                for (col, &x) in layer.wt.chunks_exact(layer.n_out).zip(src.iter()) {
                    for (d, &w) in dst.iter_mut().zip(col) {
                        *d += w * x;
                    }
                }
            } else {
                // A narrow (output) layer: too few outputs to vectorize across, so one
                // register sum per output, in the same order.
                for (row, &b) in layer.w.chunks_exact(layer.n_in).zip(&layer.b) {
                    let mut s = b;
                    for (&w, &x) in row.iter().zip(src.iter()) {
                        s += w * x;
                    }
                    dst.push(s);
                }
            }
            if l != last {
                crate::special::tanh_in_place(dst);
            }
            buf.swap(0, 1);
        }
        out.copy_from_slice(&buf[0][..self.n_out()]);
    }
}

/// Paths per tile of [`Mlp::forward_batch`]: two AVX2 registers of each output.
const TILE_P: usize = 8;
/// Outputs per tile: 4 x 8 accumulators stay in registers.
const TILE_O: usize = 4;

impl Dense {
    /// `dst[o * np + p] = b[o] + sum_i w[o][i] src[i * np + p]` for `np` paths (a multiple
    /// of [`TILE_P`]), activations unit-major. Each sum runs `b + w_0 x_0 + w_1 x_1 + ...`
    /// in that order, one rounding per multiply and per add, as in [`Mlp::forward`]: the
    /// results are bitwise the same. A tile of 4 outputs x 8 paths keeps its
    /// accumulators in registers, so the layer runs at the multiply-add throughput instead
    /// of the store throughput of the one-path loop.
    fn forward_batch(&self, src: &[f64], np: usize, dst: &mut [f64]) {
        debug_assert_eq!(np % TILE_P, 0);
        let mut o = 0;
        while o < self.n_out {
            // A narrow last tile (an output layer of 2 or 3) still keeps all its rows'
            // sums in flight at once: independent chains instead of one at a time.
            match self.n_out - o {
                1 => self.tile::<1>(src, np, o, dst),
                2 => self.tile::<2>(src, np, o, dst),
                3 => self.tile::<3>(src, np, o, dst),
                _ => self.tile::<TILE_O>(src, np, o, dst),
            }
            o += TILE_O.min(self.n_out - o);
        }
    }

    /// Outputs `o..o + R` of [`forward_batch`](Self::forward_batch) for all `np` paths.
    #[inline(always)]
    fn tile<const R: usize>(&self, src: &[f64], np: usize, o: usize, dst: &mut [f64]) {
        let n_in = self.n_in;
        let rows: [&[f64]; R] =
            std::array::from_fn(|r| &self.w[(o + r) * n_in..(o + r + 1) * n_in]);
        for p in (0..np).step_by(TILE_P) {
            let mut acc: [[f64; TILE_P]; R] = std::array::from_fn(|r| [self.b[o + r]; TILE_P]);
            for i in 0..n_in {
                let x: &[f64; TILE_P] = src[i * np + p..i * np + p + TILE_P].try_into().unwrap();
                for r in 0..R {
                    let w = rows[r][i];
                    for (a, &x) in acc[r].iter_mut().zip(x) {
                        *a += w * x;
                    }
                }
            }
            for (r, a) in acc.iter().enumerate() {
                dst[(o + r) * np + p..(o + r) * np + p + TILE_P].copy_from_slice(a);
            }
        }
    }
}

impl Mlp {
    /// [`forward`](Self::forward) for a batch of `n` paths: `z(p, inputs)` writes path
    /// `p`'s inputs, and `out(p, outputs, inputs)` receives each path's outputs (with the
    /// inputs it was given). Bitwise the same as one `forward` per path (each sum in the
    /// same order, the same `tanh`); the layers are matrix products over tiles of paths,
    /// in this thread's scratch buffers (no allocation once they have grown).
    pub fn forward_batch(
        &self,
        n: usize,
        mut z: impl FnMut(usize, &mut [f64]),
        mut out: impl FnMut(usize, &[f64], &[f64]),
    ) {
        let np = n.div_ceil(TILE_P) * TILE_P;
        let (k, m) = (self.n_in(), self.n_out());
        let last = self.layers.len() - 1;
        SCRATCH.with_borrow_mut(|[src, dst, inp, row]| {
            inp.clear();
            inp.resize(k * n, 0.0);
            for (p, r) in inp.chunks_exact_mut(k).enumerate() {
                z(p, r);
            }
            src.clear();
            src.resize(k * np, 0.0);
            for (p, r) in inp.chunks_exact(k).enumerate() {
                for (i, &v) in r.iter().enumerate() {
                    src[i * np + p] = v;
                }
            }
            for (l, layer) in self.layers.iter().enumerate() {
                // Every entry is written by the layer: resizing only (no fill once the
                // buffer has grown).
                dst.resize(layer.n_out * np, 0.0);
                layer.forward_batch(src, np, dst);
                if l != last {
                    crate::special::tanh_in_place(dst);
                }
                std::mem::swap(src, dst);
            }
            row.clear();
            row.resize(m, 0.0);
            for (p, r) in inp.chunks_exact(k).enumerate() {
                for (o, v) in row.iter_mut().enumerate() {
                    *v = src[o * np + p];
                }
                out(p, row, r);
            }
        });
    }
}

/// JSON description of one network.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NetDescription {
    /// Tensor-name prefixes of the dense layers in order: `"drift.0"` reads
    /// `drift.0.weight` and `drift.0.bias`.
    pub layers: Vec<String>,
}

/// The JSON description written beside the weights.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Description {
    pub format: String,
    pub version: u32,
    /// Must be `["theta_h", "theta_k", "omega_h", "omega_k", "u"]`.
    pub inputs: Vec<String>,
    pub input_mean: Vec<f64>,
    pub input_std: Vec<f64>,
    pub activation: String,
    pub drift: NetDescription,
    pub diffusion: NetDescription,
    /// `s_a`, rad/s², per velocity.
    pub drift_scale: [f64; 2],
    /// `s_b`, rad s^(-3/2).
    pub diffusion_scale: f64,
    /// `r`, in standard deviations of the training inputs.
    pub gate_radius: f64,
    /// `c`, the per-joint gain on the diffusion network's factor `B` (default `[1, 1]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diffusion_gain: Option<[f64; 2]>,
    /// Valve setting used when the config does not set `model.knee.valve`.
    pub valve: f64,
    /// The pendulum prior: a `[model]` table of `kind = "two_link"` (resolved SI values).
    pub prior: serde_json::Value,
    /// Free-form training record (data, losses, seed); not read by the solver.
    #[serde(default)]
    pub training: serde_json::Value,
}

/// The trained Neural SDE.
#[derive(Debug, Clone)]
pub struct NeuralSdeModel {
    pub prior: TwoLinkModel,
    pub valve: f64,
    pub mean: [f64; 5],
    pub std: [f64; 5],
    pub drift: Mlp,
    pub diffusion: Mlp,
    pub drift_scale: [f64; 2],
    pub diffusion_scale: f64,
    pub diffusion_gain: [f64; 2],
    pub gate_radius: f64,
}

pub const INPUTS: [&str; 5] = ["theta_h", "theta_k", "omega_h", "omega_k", "u"];

fn softplus(x: f64) -> f64 {
    // log(1 + e^x) without overflow; matches torch.nn.functional.softplus (beta = 1)
    // to rounding (torch switches to x above 20, where the difference is < 1e-9 relative).
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

impl NeuralSdeModel {
    fn inputs(&self, x: [f64; 4]) -> [f64; 5] {
        let v = [x[0], x[1], x[2], x[3], self.valve];
        std::array::from_fn(|i| (v[i] - self.mean[i]) / self.std[i])
    }

    /// The data gate `g(z)` at state `x`.
    pub fn gate(&self, x: [f64; 4]) -> f64 {
        self.gate_z(&self.inputs(x))
    }

    fn gate_z(&self, z: &[f64; 5]) -> f64 {
        let s: f64 = z
            .iter()
            .map(|zi| {
                let e = (zi.abs() - self.gate_radius).max(0.0);
                e * e
            })
            .sum();
        (-0.5 * s).exp()
    }

    /// The learned correction `g(z) s_a ⊙ N_a(z)` alone.
    pub fn correction(&self, x: [f64; 4]) -> [f64; 2] {
        let z = self.inputs(x);
        let mut out = [0.0; 2];
        self.drift.forward(&z, &mut out);
        let g = self.gate_z(&z);
        [
            g * self.drift_scale[0] * out[0],
            g * self.drift_scale[1] * out[1],
        ]
    }

    /// [`correction`](Self::correction) at each state of `xs`, into `out`: one network
    /// evaluation per layer for the whole batch ([`Mlp::forward_batch`]), bitwise what
    /// `correction` gives per state.
    pub fn correction_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        self.drift.forward_batch(
            xs.len(),
            |p, z| z.copy_from_slice(&self.inputs(xs[p])),
            |p, n, z| {
                let g = self.gate_z(z.try_into().expect("five inputs"));
                out[p] = [
                    g * self.drift_scale[0] * n[0],
                    g * self.drift_scale[1] * n[1],
                ];
            },
        );
    }

    /// `out[p] = a_prior(xs[p]) + out[p]` (the order of [`accel`](Model::accel)), the
    /// prior through its own batch (vectorized trigonometry), bitwise its `accel`. What a
    /// batched drift adds to its correction, exact or tabulated.
    pub(crate) fn add_prior_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        const CHUNK: usize = 64;
        let mut prior = [[0.0; 2]; CHUNK];
        for (xs, out) in xs.chunks(CHUNK).zip(out.chunks_mut(CHUNK)) {
            let prior = &mut prior[..xs.len()];
            self.prior.accel_batch(xs, prior);
            for (o, a) in out.iter_mut().zip(prior.iter()) {
                *o = [a[0] + o[0], a[1] + o[1]];
            }
        }
    }

    /// Load weights and description; `valve` overrides the description's.
    pub fn load(
        weights: &Path,
        prior: TwoLinkModel,
        d: &Description,
        valve: Option<f64>,
    ) -> Result<Self> {
        let bytes = std::fs::read(weights).map_err(|e| FpError::TableFile {
            path: weights.display().to_string(),
            detail: format!("cannot read the weights: {e}"),
        })?;
        Self::from_bytes(&bytes, &weights.display().to_string(), prior, d, valve)
    }

    /// As [`load`](Self::load), from the bytes of a safetensors file (`origin` names it
    /// in errors).
    pub fn from_bytes(
        bytes: &[u8],
        origin: &str,
        mut prior: TwoLinkModel,
        d: &Description,
        valve: Option<f64>,
    ) -> Result<Self> {
        let bad = |detail: String| FpError::TableFile {
            path: origin.to_string(),
            detail,
        };
        if d.format != FORMAT || d.version != 1 {
            return Err(bad(format!(
                "description has format {:?} version {}, expected {FORMAT:?} version 1",
                d.format, d.version
            )));
        }
        if d.inputs != INPUTS {
            return Err(bad(format!(
                "description `inputs` = {:?}, expected {:?}",
                d.inputs, INPUTS
            )));
        }
        if d.activation != "tanh" {
            return Err(bad(format!(
                "description `activation` = {:?}, only \"tanh\" is supported",
                d.activation
            )));
        }
        let five = |key: &str, v: &[f64], positive: bool| -> Result<[f64; 5]> {
            if v.len() != 5 || !v.iter().all(|x| x.is_finite() && (!positive || *x > 0.0)) {
                return Err(bad(format!(
                    "description `{key}` = {v:?}: expected 5 finite values{}",
                    if positive { " > 0" } else { "" }
                )));
            }
            Ok([v[0], v[1], v[2], v[3], v[4]])
        };
        let mean = five("input_mean", &d.input_mean, false)?;
        let std = five("input_std", &d.input_std, true)?;
        let scales_ok = d.drift_scale.iter().all(|s| s.is_finite() && *s > 0.0)
            && d.diffusion_scale.is_finite()
            && d.diffusion_scale > 0.0
            && d.gate_radius.is_finite()
            && d.gate_radius >= 0.0;
        if !scales_ok {
            return Err(bad(format!(
                "description scales: drift_scale {:?}, diffusion_scale {}, gate_radius {} (need > 0, > 0, >= 0)",
                d.drift_scale, d.diffusion_scale, d.gate_radius
            )));
        }
        let gain = d.diffusion_gain.unwrap_or([1.0, 1.0]);
        if !gain.iter().all(|g| g.is_finite() && *g > 0.0) {
            return Err(bad(format!(
                "description `diffusion_gain` = {gain:?}: expected 2 finite values > 0"
            )));
        }
        let u = valve.unwrap_or(d.valve);
        if !(0.0..=1.0).contains(&u) {
            return Err(bad(format!("valve {u} outside [0, 1]")));
        }
        prior.knee.valve = u;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f64>> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("tensor `{name}` is missing")))?;
            if t.shape() != shape {
                return Err(bad(format!(
                    "tensor `{name}` has shape {:?}, expected {shape:?}",
                    t.shape()
                )));
            }
            let data = t.data();
            let v: Vec<f64> = match t.dtype() {
                safetensors::Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                    .collect(),
                safetensors::Dtype::F32 => data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                    .collect(),
                other => {
                    return Err(bad(format!(
                        "tensor `{name}` has dtype {other:?}, expected F64 or F32"
                    )))
                }
            };
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("tensor `{name}` entry {i} is {}", v[i])));
            }
            Ok(v)
        };
        let net = |desc: &NetDescription, n_out: usize, what: &str| -> Result<Mlp> {
            if desc.layers.is_empty() {
                return Err(bad(format!("description `{what}.layers` is empty")));
            }
            let mut layers = Vec::new();
            let mut n_in = 5;
            for (k, prefix) in desc.layers.iter().enumerate() {
                let wname = format!("{prefix}.weight");
                let t = st
                    .tensor(&wname)
                    .map_err(|_| bad(format!("tensor `{wname}` is missing")))?;
                let sh = t.shape().to_vec();
                if sh.len() != 2 || sh[1] != n_in {
                    return Err(bad(format!(
                        "tensor `{wname}` has shape {sh:?}, expected [_, {n_in}]"
                    )));
                }
                let out = sh[0];
                if k + 1 == desc.layers.len() && out != n_out {
                    return Err(bad(format!(
                        "last `{what}` layer `{wname}` has {out} outputs, expected {n_out}"
                    )));
                }
                layers.push(Dense::new(
                    n_in,
                    out,
                    read(&wname, &[out, n_in])?,
                    read(&format!("{prefix}.bias"), &[out])?,
                ));
                n_in = out;
            }
            Ok(Mlp { layers })
        };
        Ok(NeuralSdeModel {
            prior,
            valve: u,
            mean,
            std,
            drift: net(&d.drift, 2, "drift")?,
            diffusion: net(&d.diffusion, 3, "diffusion")?,
            drift_scale: d.drift_scale,
            diffusion_scale: d.diffusion_scale,
            diffusion_gain: gain,
            gate_radius: d.gate_radius,
        })
    }
}

impl Model for NeuralSdeModel {
    fn name(&self) -> &str {
        "mlp"
    }

    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        let a = self.prior.accel(x);
        let c = self.correction(x);
        [a[0] + c[0], a[1] + c[1]]
    }

    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
        let z = self.inputs(x);
        let mut n = [0.0; 3];
        self.diffusion.forward(&z, &mut n);
        self.diffusion_from(n)
    }

    /// One network evaluation per layer for the whole batch ([`Mlp::forward_batch`]);
    /// bitwise what `accel` gives per state.
    fn accel_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        self.correction_batch(xs, out);
        self.add_prior_batch(xs, out);
    }

    /// As [`accel_batch`](Model::accel_batch) for the diffusion network.
    fn diffusion_batch(&self, xs: &[[f64; 4]], out: &mut [VelDiffusion]) {
        self.diffusion.forward_batch(
            xs.len(),
            |p, z| z.copy_from_slice(&self.inputs(xs[p])),
            |p, n, _| out[p] = self.diffusion_from([n[0], n[1], n[2]]),
        );
    }
}

impl NeuralSdeModel {
    /// `D = 1/2 B B^T` from the diffusion network's outputs `n`.
    fn diffusion_from(&self, n: [f64; 3]) -> VelDiffusion {
        let s = self.diffusion_scale;
        let [ch, ck] = self.diffusion_gain;
        let (l11, l21, l22) = (
            ch * s * softplus(n[0]),
            ck * s * n[1],
            ck * s * softplus(n[2]),
        );
        VelDiffusion {
            d33: 0.5 * l11 * l11,
            d34: 0.5 * l11 * l21,
            d44: 0.5 * (l21 * l21 + l22 * l22),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Mlp;

    /// The column-ordered evaluation gives bitwise the row-by-row dot products of
    /// `tanh(W x + b)` (each output summed in the same order), on a 5-64-64-3 network
    /// with weights from a fixed linear congruential sequence.
    #[test]
    fn forward_equals_the_row_by_row_dot_products_bitwise() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let sizes = [5, 64, 64, 3];
        let net = Mlp::pseudo_random(&sizes, 0x2545_f491_4f6c_dd1d, 0.5);
        for _ in 0..20 {
            let z: Vec<f64> = (0..5).map(|_| 4.0 * next()).collect();
            let mut h = z.clone();
            for (l, layer) in net.layers.iter().enumerate() {
                h = (0..layer.n_out)
                    .map(|o| {
                        let mut s = layer.b[o];
                        for i in 0..layer.n_in {
                            s += layer.w[o * layer.n_in + i] * h[i];
                        }
                        if l + 1 < net.layers.len() {
                            crate::special::tanh(s)
                        } else {
                            s
                        }
                    })
                    .collect();
            }
            let mut out = [0.0; 3];
            net.forward(&z, &mut out);
            assert_eq!(out.map(f64::to_bits), [h[0], h[1], h[2]].map(f64::to_bits));
        }
        // The batched evaluation: bitwise one `forward` per path, for a batch that is not
        // a whole number of tiles (13 paths; the 3-output layer is a partial tile).
        let zs: Vec<Vec<f64>> = (0..13)
            .map(|_| (0..5).map(|_| 4.0 * next()).collect())
            .collect();
        let mut got = vec![[0.0; 3]; 13];
        net.forward_batch(
            13,
            |p, z| z.copy_from_slice(&zs[p]),
            |p, o, z| {
                assert_eq!(z, &zs[p][..]);
                got[p].copy_from_slice(o)
            },
        );
        for (z, g) in zs.iter().zip(&got) {
            let mut want = [0.0; 3];
            net.forward(z, &mut want);
            assert_eq!(g.map(f64::to_bits), want.map(f64::to_bits));
        }
    }
}
