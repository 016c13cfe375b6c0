"""Neural SDE identification of the swing leg (PyTorch), paper §2.

Model (the same one ``fp-core`` evaluates natively as ``model.kind = "mlp"``, see
``crates/fp-core/src/model/mlp.rs``)::

    d theta = omega dt
    d omega = [a_prior(x; u) + g(z) s_a * N_a(z)] dt + B(x) dW,     z = (x - mean) / std
    g(z)    = exp(-1/2 sum_i max(0, |z_i| - r)^2)
    B       = diag(c) s_b [[softplus(n0), 0], [n1, softplus(n2)]],  (n0, n1, n2) = N_b(z),  D = 1/2 B B^T

``a_prior`` is the two-link pendulum (docs/method.md, "The model") with the prior's
parameters; ``N_a`` and ``N_b`` are tanh MLPs. The last drift layer starts at zero, so training starts from the
pendulum, and the gate ``g`` returns the drift to the pendulum outside the data box.
``c`` (``diffusion_gain``, 1 while training) is set afterwards from the likelihood of the
measured angles (:mod:`fpgait.identify.kalman`).

Training objective, by Euler–Maruyama transitions of the sampled data (``dt`` = the
sampling interval)::

    L_total  = lambda_data L_data + lambda_physics L_physics
    L_data   = NLL + lambda_traj MSE
    NLL      = mean_n w_n [ 1/2 r_n^T S_n^-1 r_n + 1/2 log det S_n ],
               r_n = omega_{n+1} - omega_n - a(x_n) dt,  S_n = B B^T dt + 2 s_m^2 I
    MSE      = mean squared error of K-step noise-free rollouts vs the data (standardized)
    L_phys   = mean of max(0, theta - range)^2 + max(0, |omega| - omega_max)^2 over
               stochastic rollouts from data states (standardized)

``w_n`` = 1 in swing and ``lambda_stance`` (small) in stance, as the paper weights stance.
The one-step Gaussian likelihood is what makes the diffusion identifiable (a trajectory
MSE alone is minimized by shrinking the noise); ``s_m`` is the velocity sensor's noise
(gyro), known from its data sheet. Reference: P. Kidger et al., ICML 2021; M. Raissi et
al., J. Comput. Phys. 378 (2019) for the physics penalty.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._extras import cpu_budget as _cpu_budget
from .._extras import require

if TYPE_CHECKING:
    from .telemetry import Telemetry

torch = require("torch", "fpgait.identify.neural_sde")
nn = torch.nn


# PyTorch sizes its thread pool by the machine's cores; in a container with a CPU quota
# that oversubscribes the quota, and the filter's many small operations then spend their
# time waiting on each other. Keep within the budget unless the user chose
# (`OMP_NUM_THREADS`, `FPGAIT_NUM_THREADS`).
if "FPGAIT_NUM_THREADS" in os.environ:
    try:
        torch.set_num_threads(max(1, int(os.environ["FPGAIT_NUM_THREADS"])))
    except ValueError:
        pass
elif "OMP_NUM_THREADS" not in os.environ and torch.get_num_threads() > _cpu_budget():
    torch.set_num_threads(_cpu_budget())

Tensor = torch.Tensor

DTYPE = torch.float64
INPUTS = ["theta_h", "theta_k", "omega_h", "omega_k", "u"]


class TwoLinkPrior(nn.Module):
    """The two-link pendulum drift (docs/method.md, "The model") in PyTorch,
    differentiable in the state.

    ``params`` is a ``[model]`` table of ``kind = "two_link"`` with every value explicit
    (``fpgait.Problem.two_link_parameters()["model"]``). Matches ``fp-core``'s
    ``TwoLinkModel::accel`` to rounding (tested).
    """

    def __init__(self, params: dict) -> None:
        super().__init__()
        self.params = copy.deepcopy(params)
        t, s = params["thigh"], params["shank"]
        self.g = float(params["gravity"])
        self.m1, self.c1, self.i1, self.l1 = t["mass"], t["com"], t["inertia"], t["length"]
        self.m2, self.c2, self.i2 = s["mass"], s["com"], s["inertia"]
        self.hip = params["hip"]
        self.knee = params["knee"]

    def mass_inverse(self, theta_k: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        beta = self.m2 * self.l1 * self.c2
        cb = beta * torch.cos(theta_k)
        m22 = self.i2 + self.m2 * self.c2**2
        m11 = self.i1 + self.m1 * self.c1**2 + self.m2 * self.l1**2 + m22 + 2.0 * cb
        m12 = -(m22 + cb)
        det = m11 * m22 - m12 * m12
        return m22 / det, -m12 / det, m11 / det  # (Mi11, Mi12 = Mi21, Mi22)

    def knee_damping(self, omega_k: Tensor, u: Tensor) -> Tensor:
        fd, ed = self.knee["flexion_damping"], self.knee["extension_damping"]
        cf = fd[0] + u * (fd[1] - fd[0])
        ce = ed[0] + u * (ed[1] - ed[0])
        s = 0.5 * (1.0 + torch.tanh(omega_k / self.knee["blend_speed"]))
        return ce + s * (cf - ce)

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        th, tk, wh, wk = x.unbind(-1)
        a11, a12, a22 = self.mass_inverse(tk)
        beta = self.m2 * self.l1 * self.c2
        sa = torch.sin(th - tk)
        g1 = self.g * ((self.m1 * self.c1 + self.m2 * self.l1) * torch.sin(th) + self.m2 * self.c2 * sa)
        g2 = -self.g * self.m2 * self.c2 * sa
        bs = beta * torch.sin(tk)
        q1 = -self.hip["damping"] * wh - self.hip["stiffness"] * (th - self.hip["rest_angle"])
        tau_k = -self.knee_damping(wk, u) * wk
        r1 = q1 - bs * wk * (wk - 2.0 * wh) - g1
        r2 = tau_k - bs * wh * wh - g2
        return torch.stack([a11 * r1 + a12 * r2, a12 * r1 + a22 * r2], dim=-1)

    def diffusion(self, x: Tensor, torque_std: Sequence[float]) -> Tensor:
        """``(D33, D34, D44)`` of generalized-torque noise ``torque_std``."""
        a11, a12, a22 = self.mass_inverse(x[..., 1])
        sh2, sk2 = torque_std[0] ** 2, torque_std[1] ** 2
        return torch.stack(
            [
                0.5 * (a11 * a11 * sh2 + a12 * a12 * sk2),
                0.5 * (a11 * a12 * sh2 + a12 * a22 * sk2),
                0.5 * (a12 * a12 * sh2 + a22 * a22 * sk2),
            ],
            dim=-1,
        )


def central_jacobian(
    f: Callable[[Tensor, Tensor], Tensor], x: Tensor, u: Tensor, eps: float = 1e-5, *, rows_u: Tensor | None = None
):
    """``f(x, u)`` ``(n, 2)`` and ``df/dx`` ``(n, 2, 4)`` by central differences of step
    ``eps`` (truncation ``O(eps^2)``), differentiable; ``f`` is evaluated once, on the
    ``9 n`` rows ``x`` and then, state by state, ``x + eps e_j``, ``x - eps e_j``.
    ``rows_u``: the valve of those rows, :func:`difference_rows` ``(u)`` (a caller that
    differentiates at many states with the same valve forms it once)."""
    n = x.shape[0]
    e = torch.eye(4, dtype=DTYPE) * eps
    xs = torch.cat([x.unsqueeze(1) + e, x.unsqueeze(1) - e], dim=1).reshape(-1, 4)
    a = f(torch.cat([x, xs]), difference_rows(u) if rows_u is None else rows_u)
    d = a[n:].reshape(n, 8, 2)
    return a[:n], (d[:, :4] - d[:, 4:]).transpose(1, 2) / (2 * eps)


def difference_rows(u: Tensor) -> Tensor:
    """The valve of :func:`central_jacobian`'s ``9 n`` rows."""
    return torch.cat([u, u.repeat_interleave(8)])


def _mlp(n_in: int, hidden: Sequence[int], n_out: int) -> nn.Sequential:
    layers, k = [], n_in
    for h in hidden:
        layers += [nn.Linear(k, h, dtype=DTYPE), nn.Tanh()]
        k = h
    layers.append(nn.Linear(k, n_out, dtype=DTYPE))
    return nn.Sequential(*layers)


class NeuralSDE(nn.Module):
    """Pendulum prior + gated MLP drift correction + Cholesky diffusion network."""

    def __init__(
        self,
        prior: TwoLinkPrior,
        mean,
        std,
        *,
        drift_hidden=(48, 48),
        diffusion_hidden=(24,),
        drift_scale=(10.0, 10.0),
        diffusion_scale=1.0,
        gate_radius=3.0,
        diffusion_gain=(1.0, 1.0),
    ):
        super().__init__()
        self.prior = prior
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, float), dtype=DTYPE))
        self.register_buffer("std", torch.as_tensor(np.asarray(std, float), dtype=DTYPE))
        self.drift = _mlp(5, drift_hidden, 2)
        self.diffusion = _mlp(5, diffusion_hidden, 3)
        with torch.no_grad():
            self.drift[-1].weight.zero_()
            self.drift[-1].bias.zero_()
        self.drift_scale = [float(v) for v in drift_scale]
        self.diffusion_scale = float(diffusion_scale)
        self.gate_radius = float(gate_radius)
        self.diffusion_gain = [float(v) for v in diffusion_gain]
        self.drift_hidden, self.diffusion_hidden = list(drift_hidden), list(diffusion_hidden)

    def _z(self, x: Tensor, u: Tensor) -> Tensor:
        return (torch.cat([x, u.unsqueeze(-1)], dim=-1) - self.mean) / self.std

    def gate(self, z: Tensor) -> Tensor:
        e = torch.clamp(z.abs() - self.gate_radius, min=0.0)
        return torch.exp(-0.5 * (e * e).sum(-1))

    def accel(self, x: Tensor, u: Tensor) -> Tensor:
        """Velocity drift ``(a3, a4)`` at states ``x`` ``(n, 4)`` and valve ``u`` ``(n,)``."""
        z = self._z(x, u)
        corr = self.drift(z) * torch.as_tensor(self.drift_scale, dtype=DTYPE)
        return self.prior(x, u) + self.gate(z).unsqueeze(-1) * corr

    def accel_and_jacobian(self, x: Tensor, u: Tensor, eps: float = 1e-5) -> tuple[Tensor, Tensor]:
        """``a(x)`` ``(n, 2)`` and ``da/dx`` ``(n, 2, 4)``, differentiable (the Kalman
        filter's linearization, :mod:`fpgait.identify.kalman`).

        The pendulum's part by central differences of step ``eps`` (truncation
        ``O(eps^2)``, about 1e-10 relative here); the gated network's exactly, by
        forward-mode differentiation: the four tangents ``dz/dx_j = e_j / std_j`` are
        carried through the layers as extra rows, ``t <- (t W^T) * (1 - h^2)`` at each
        tanh layer ``h``, so a tangent costs a matrix product and a product with the
        layer's derivative, not a network evaluation (measured: 13 % faster than
        central differences of the whole drift, nine network evaluations per state,
        with the backward pass; the two agree to 2e-10 relative)."""
        a, jac, _ = self.linearization(u, eps, diffusion=False)(x)
        return a, jac

    def linearization(self, u: Tensor, eps: float = 1e-5, *, diffusion: bool = True):
        """What the Kalman filter asks at each step of strides with valves ``u``
        ``(n,)``: a function of the states ``x`` ``(n, 4)`` returning ``a(x)``,
        ``da/dx`` (as :meth:`accel_and_jacobian`) and, with ``diffusion``,
        :meth:`cholesky` ``(x, u)`` (else None). The terms that do not depend on ``x``
        (the difference rows' valves, the first layer's tangents, the scales) are formed
        once, here, and the normalized state once per call for both networks: the
        filter's cost is the count of tensor operations per step more than their size."""
        rows_u = difference_rows(u)
        layers = [m for m in self.drift if isinstance(m, nn.Linear)]
        inv_std = 1.0 / self.std[:4]
        # d z / d x_j = e_j / std_j: the first layer's columns, one per state.
        t0 = (layers[0].weight[:, :4] * inv_std).t().unsqueeze(1)  # (4, 1, width)
        scale = torch.as_tensor(self.drift_scale, dtype=DTYPE)

        def terms(x: Tensor):
            n = x.shape[0]
            a_prior, j_prior = central_jacobian(self.prior, x, u, eps, rows_u=rows_u)
            z = self._z(x, u)
            h, t = z, t0
            for k, layer in enumerate(layers):
                pre = nn.functional.linear(h, layer.weight, layer.bias)
                tn = t if k == 0 else t @ layer.weight.t()
                if k < len(layers) - 1:
                    h = torch.tanh(pre)
                    t = tn * (1 - h * h)
                else:
                    h, t = pre, tn
            corr = h * scale  # (n, 2)
            j_corr = (t.expand(4, n, 2) * scale).permute(1, 2, 0)  # (n, 2, 4)
            gate = self.gate(z)
            # d gate / d x_j = -gate max(0, |z_j| - r) sign(z_j) / std_j.
            ez = torch.clamp(z[:, :4].abs() - self.gate_radius, min=0.0)
            d_gate = -gate.unsqueeze(-1) * ez * torch.sign(z[:, :4]) * inv_std
            a = a_prior + gate.unsqueeze(-1) * corr
            jac = j_prior + gate.view(n, 1, 1) * j_corr + corr.unsqueeze(-1) * d_gate.unsqueeze(1)
            return a, jac, self._cholesky_of(z) if diffusion else None

        return terms

    def cholesky(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(l11, l21, l22)`` of ``B``; ``D = 1/2 B B^T``."""
        return self._cholesky_of(self._z(x, u))

    def _cholesky_of(self, z: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        n = self.diffusion(z)
        s = self.diffusion_scale
        ch, ck = self.diffusion_gain
        sp = nn.functional.softplus
        return ch * s * sp(n[..., 0]), ck * s * n[..., 1], ck * s * sp(n[..., 2])

    def diffusion_matrix(self, x: Tensor, u: Tensor) -> Tensor:
        """``(D33, D34, D44)``."""
        l11, l21, l22 = self.cholesky(x, u)
        return torch.stack([0.5 * l11 * l11, 0.5 * l11 * l21, 0.5 * (l21 * l21 + l22 * l22)], dim=-1)


@dataclass
class TrainConfig:
    """Training settings (``[training]`` of ``fpgait train``'s TOML)."""

    epochs: int = 80
    batch_size: int = 2048
    lr: float = 3e-3
    seed: int = 0
    lambda_data: float = 1.0
    lambda_physics: float = 1.0
    lambda_traj: float = 0.1
    lambda_stance: float = 0.01
    rollout_steps: int = 10
    rollout_batch: int = 128
    physics_steps: int = 20
    physics_batch: int = 64
    physics_every: int = 4
    validation_fraction: float = 0.2
    patience: int = 10
    velocity_noise_std: float = 0.0
    #: Angle sensor noise (rad) for the ``"angles"`` transition; None: estimated.
    angle_noise_std: float | None = None
    #: ``"linearized"``, ``"euler"``, ``"angles"``, or ``"auto"``: ``"angles"`` when the
    #: telemetry's rates were differentiated from its angles, else ``"linearized"``.
    transition: str = "auto"
    drift_hidden: tuple = (48, 48)
    diffusion_hidden: tuple = (24,)
    gate_radius: float = 3.0
    theta_range_deg: dict = field(default_factory=lambda: {"theta_h": [-45.0, 80.0], "theta_k": [-5.0, 120.0]})
    omega_max: list = field(default_factory=lambda: [12.0, 20.0])
    threads: int | None = None


@dataclass
class TrainResult:
    model: NeuralSDE
    history: list
    best_epoch: int
    stopped_early: bool
    wall_s: float
    split: dict
    transition: str = "linearized"
    angle_noise_std: float | None = None


def _dataset(tel: Telemetry) -> dict:
    """Transitions ``x_n -> x_{n+1}`` within one trial: states, valve, ``dt``, whether
    both samples are swing, and the swing stride (``-1`` otherwise); ``xm`` is
    ``x_{n-1}`` and ``has_prev`` whether it is in the same trial (the angle transition
    needs three samples)."""
    i0, i1 = tel.transitions()
    x = tel.states
    swing = tel.swing[i0] & tel.swing[i1]
    im = np.maximum(i0 - 1, 0)
    has_prev = (i0 >= 1) & (tel.trial[im] == tel.trial[i0])
    return {
        "x0": x[i0],
        "x1": x[i1],
        "xm": x[im],
        "has_prev": has_prev,
        "u": tel.valve[i0],
        "dt": tel.time[i1] - tel.time[i0],
        "swing": swing,
        "stride": np.where(swing, tel.stride[i0], -1),
    }


def em_step(x: Tensor, a: Tensor, chol: tuple[Tensor, Tensor, Tensor], h: float, e: Tensor) -> Tensor:
    """One Euler–Maruyama step of ``d theta = omega dt``, ``d omega = a dt + B dW``:
    ``chol = (l11, l21, l22)`` of ``B``, ``e`` standard normals ``(n, 2)``, step ``h``."""
    l11, l21, l22 = chol
    e = e * math.sqrt(h)
    dw = torch.stack([l11 * e[:, 0], l21 * e[:, 0] + l22 * e[:, 1]], dim=-1)
    return torch.cat([x[:, :2] + x[:, 2:] * h, x[:, 2:] + a * h + dw], dim=-1)


def resolve_transition(transition: str, tel: Telemetry) -> str:
    """``"auto"``: ``"angles"`` for differentiated rates, ``"linearized"`` for recorded ones."""
    if transition == "auto":
        return "linearized" if tel.velocity_source == "recorded" else "angles"
    return transition


def _split_strides(strides: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    ids = np.unique(strides[strides >= 0])
    rng = np.random.default_rng(seed)
    rng.shuffle(ids)
    n_val = max(1, int(round(fraction * len(ids))))
    return np.sort(ids[n_val:]), np.sort(ids[:n_val])


def nll_terms(
    model: NeuralSDE,
    x0: Tensor,
    x1: Tensor,
    u: Tensor,
    dt: float,
    velocity_noise_std: float,
    transition: str = "linearized",
    xm: Tensor | None = None,
    angle_noise_std: float = 0.0,
) -> Tensor:
    """Per-transition Gaussian negative log-likelihood of one sampled step.

    ``"angles"`` (telemetry without recorded rates): the second difference of the angles,
    ``r = (theta_{n+1} - 2 theta_n + theta_{n-1}) / dt - a(x_n) dt``, with covariance
    ``2/3 G dt + 6 s^2 / dt^2 I`` (the force averaged by the tent kernel centred on
    ``t_n``, plus the angle sensor's noise ``s = angle_noise_std`` twice differenced);
    the differentiated velocities enter only ``a(x_n)``: the one-step difference of
    smoothed rates, which the other transitions take as the velocity increment, is a
    smoothed acceleration, and fitting it gave a hip drift error of 8 rad/s^2 (RMS over
    the swing) on synthetic telemetry where this transition gives 2
    (docs/identification.md, "Without gyroscopes").


    ``"euler"``: the Euler–Maruyama transition ``N(a dt, G dt)``, ``G = B B^T``. Its mean and
    covariance are biased by ``O(J dt)`` where the velocity Jacobian ``J = da/d omega`` is
    large: a stiff knee valve has ``|J| dt ~ 0.2`` at 5 ms sampling, so the diffusion
    comes out ~10 % low. ``"linearized"`` (default): the same Gaussian with the
    ``O(dt^2)`` terms of the locally linearized velocity dynamics (Ozaki/Shoji local
    linearization), ``mean = a dt + 1/2 J a dt^2``,
    ``cov = G dt + 1/2 (J G + G J^T) dt^2``, with ``J`` by central differences; it uses
    ``x_n`` only, so the measurement noise of ``x_{n+1}`` does not leak into the drift.
    Both add the sensor noise ``2 s_m^2 I`` of the two velocity readings.
    """
    a = model.accel(x0, u)
    l11, l21, l22 = model.cholesky(x0, u)
    g11, g12, g22 = l11 * l11, l11 * l21, l21 * l21 + l22 * l22
    h = dt.unsqueeze(-1)
    if transition == "angles":
        r = (x1[:, :2] - 2 * x0[:, :2] + xm[:, :2]) / h - a * h
        m = 6.0 * angle_noise_std**2 / (dt * dt)
        s11, s12, s22 = 2 / 3 * g11 * dt + m, 2 / 3 * g12 * dt, 2 / 3 * g22 * dt + m
        det = torch.clamp(s11 * s22 - s12 * s12, min=1e-300)
        q = (s22 * r[:, 0] ** 2 - 2 * s12 * r[:, 0] * r[:, 1] + s11 * r[:, 1] ** 2) / det
        return 0.5 * q + 0.5 * torch.log(det) + math.log(2 * math.pi)
    mean = a * h
    c11, c12, c22 = g11 * dt, g12 * dt, g22 * dt
    if transition == "linearized":
        eps = 1e-5
        cols = []
        for k in (2, 3):
            e = torch.zeros(4, dtype=DTYPE)
            e[k] = eps
            cols.append((model.accel(x0 + e, u) - model.accel(x0 - e, u)) / (2 * eps))
        # J[i][j] = d a_i / d omega_j; cols[j][:, i]
        j11, j21, j12, j22 = cols[0][:, 0], cols[0][:, 1], cols[1][:, 0], cols[1][:, 1]
        mean = mean + 0.5 * torch.stack([j11 * a[:, 0] + j12 * a[:, 1], j21 * a[:, 0] + j22 * a[:, 1]], -1) * h * h
        d2 = 0.5 * dt * dt
        # (J G + G J^T) entries
        jg11 = j11 * g11 + j12 * g12
        jg12 = j11 * g12 + j12 * g22
        jg21 = j21 * g11 + j22 * g12
        jg22 = j21 * g12 + j22 * g22
        c11 = c11 + d2 * 2 * jg11
        c12 = c12 + d2 * (jg12 + jg21)
        c22 = c22 + d2 * 2 * jg22
    elif transition != "euler":
        raise ValueError(f"transition = {transition!r}: expected 'euler', 'linearized' or 'angles'")
    r = (x1[:, 2:] - x0[:, 2:]) - mean
    m = 2.0 * velocity_noise_std**2
    s11, s12, s22 = c11 + m, c12, c22 + m
    det = torch.clamp(s11 * s22 - s12 * s12, min=1e-300)
    q = (s22 * r[:, 0] ** 2 - 2 * s12 * r[:, 0] * r[:, 1] + s11 * r[:, 1] ** 2) / det
    return 0.5 * q + 0.5 * torch.log(det) + math.log(2 * math.pi)


def train(
    tel: Telemetry, prior_params: dict, cfg: TrainConfig | None = None, *, progress: bool = True, log=None
) -> TrainResult:
    """Fit a :class:`NeuralSDE` to telemetry ``tel`` (:class:`fpgait.identify.telemetry.Telemetry`)."""
    cfg = cfg or TrainConfig()
    torch.manual_seed(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    d = _dataset(tel)
    transition = resolve_transition(cfg.transition, tel)
    train_ids, val_ids = _split_strides(d["stride"], cfg.validation_fraction, cfg.seed)
    swing = d["swing"]
    if transition == "angles":
        swing = swing & d["has_prev"]
    in_train = swing & np.isin(d["stride"], train_ids)
    in_val = swing & np.isin(d["stride"], val_ids)
    # Training uses the training strides' swing and every stance transition (with the
    # small weight lambda_stance, as the paper does); validation scores swing only.
    use = in_train | (~swing & (d["has_prev"] | (transition != "angles")))
    T = lambda a: torch.tensor(np.array(a, dtype=np.float64))  # noqa: E731
    x0, x1, u, dt = T(d["x0"][use]), T(d["x1"][use]), T(d["u"][use]), T(d["dt"][use])
    xm, vxm = T(d["xm"][use]), T(d["xm"][in_val])
    w = T(np.where(swing[use], 1.0, cfg.lambda_stance))
    vx0, vx1, vu, vdt = T(d["x0"][in_val]), T(d["x1"][in_val]), T(d["u"][in_val]), T(d["dt"][in_val])
    # Normalization and scales from the swing training data.
    xs = np.concatenate([d["x0"][in_train], d["u"][in_train, None]], axis=1)
    mean, std = xs.mean(0), xs.std(0)
    std = np.where(std > 1e-9, std, 1.0)
    prior = TwoLinkPrior(prior_params)
    angle_noise = cfg.angle_noise_std
    if transition == "angles" and angle_noise is None:
        # The angle sensor's noise, estimated once from the prior's residuals.
        from .sensors import angle_noise_std

        angle_noise = angle_noise_std(prior_as_model(prior), tel, train_ids)
    angle_noise = float(angle_noise or 0.0)
    with torch.no_grad():
        a0 = prior(x0[swing[use]], u[swing[use]])
        r0 = (x1[swing[use]][:, 2:] - x0[swing[use]][:, 2:]) - a0 * dt[swing[use]].unsqueeze(-1)
        acc_res = r0 / dt[swing[use]].unsqueeze(-1)
        drift_scale = acc_res.std(0).clamp(min=1.0).tolist()
        # sqrt(var(increment) / dt) ~ the size of B's entries
        diffusion_scale = float(torch.sqrt((r0.var(0) / dt[swing[use]].mean()).mean()).clamp(min=1e-3))
    model = NeuralSDE(
        prior,
        mean,
        std,
        drift_hidden=cfg.drift_hidden,
        diffusion_hidden=cfg.diffusion_hidden,
        drift_scale=drift_scale,
        diffusion_scale=diffusion_scale,
        gate_radius=cfg.gate_radius,
    )
    with torch.no_grad():
        # softplus(0.5413) = 1: B starts at diffusion_scale * I (the residuals' scale).
        model.diffusion[-1].weight.mul_(0.1)
        model.diffusion[-1].bias.copy_(torch.tensor([0.5413, 0.0, 0.5413], dtype=DTYPE))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    # Rollout windows: start indices in the training swing whose next K samples stay in
    # the same stride.
    stride_of = tel.stride
    K = cfg.rollout_steps
    starts = np.flatnonzero(np.isin(stride_of, train_ids))
    starts = starts[(starts + K < len(tel)) & (stride_of[np.minimum(starts + K, len(tel) - 1)] == stride_of[starts])]
    Xall = T(tel.states)
    Uall = T(tel.valve)
    tall = T(tel.time)
    sd_state = T(tel.states[tel.swing].std(0))
    lo = torch.tensor(
        [math.radians(cfg.theta_range_deg["theta_h"][0]), math.radians(cfg.theta_range_deg["theta_k"][0])], dtype=DTYPE
    )
    hi = torch.tensor(
        [math.radians(cfg.theta_range_deg["theta_h"][1]), math.radians(cfg.theta_range_deg["theta_k"][1])], dtype=DTYPE
    )
    wmax = torch.tensor(cfg.omega_max, dtype=DTYPE)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    dt_mean = float(dt[swing[use]].mean())

    def rollout_mse():
        if len(starts) == 0 or cfg.lambda_traj == 0:
            return torch.zeros((), dtype=DTYPE)
        sel = torch.as_tensor(
            starts[torch.randint(len(starts), (min(cfg.rollout_batch, len(starts)),), generator=gen).numpy()]
        )
        x = Xall[sel]
        uu = Uall[sel]
        err = torch.zeros((), dtype=DTYPE)
        for k in range(K):
            h = (tall[sel + k + 1] - tall[sel + k]).unsqueeze(-1)
            a = model.accel(x, uu)
            x = torch.cat([x[:, :2] + x[:, 2:] * h, x[:, 2:] + a * h], dim=-1)
            err = err + (((x - Xall[sel + k + 1]) / sd_state) ** 2).mean()
        return err / K

    def physics():
        if cfg.lambda_physics == 0:
            return torch.zeros((), dtype=DTYPE)
        sel = (
            torch.as_tensor(
                starts[torch.randint(len(starts), (min(cfg.physics_batch, len(starts)),), generator=gen).numpy()]
            )
            if len(starts)
            else torch.arange(min(cfg.physics_batch, len(Xall)))
        )
        x = Xall[sel]
        uu = Uall[sel]
        pen = torch.zeros((), dtype=DTYPE)
        for _ in range(cfg.physics_steps):
            e = torch.randn((len(sel), 2), dtype=DTYPE, generator=gen)
            x = em_step(x, model.accel(x, uu), model.cholesky(x, uu), dt_mean, e)
            over_t = torch.relu(x[:, :2] - hi) + torch.relu(lo - x[:, :2])
            over_w = torch.relu(x[:, 2:].abs() - wmax)
            pen = pen + ((over_t / sd_state[:2]) ** 2).sum(-1).mean() + ((over_w / sd_state[2:]) ** 2).sum(-1).mean()
        return pen / cfg.physics_steps

    def val_nll():
        with torch.no_grad():
            return float(
                nll_terms(model, vx0, vx1, vu, vdt, cfg.velocity_noise_std, transition, vxm, angle_noise).mean()
            )

    history = []
    best = (math.inf, 0, copy.deepcopy(model.state_dict()))
    bad = 0
    stopped = False
    t0 = _time.perf_counter()
    n = len(x0)
    bs = min(cfg.batch_size, n)
    steps_per_epoch = max(1, n // bs)
    total_steps = cfg.epochs * steps_per_epoch
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total_steps, eta_min=cfg.lr * 0.05)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.epochs, desc="train", unit="epoch", leave=False)
    step = 0
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        sums = np.zeros(4)
        for b in range(steps_per_epoch):
            idx = perm[b * bs : (b + 1) * bs]
            opt.zero_grad()
            wb = w[idx]
            nll = (
                wb
                * nll_terms(
                    model, x0[idx], x1[idx], u[idx], dt[idx], cfg.velocity_noise_std, transition, xm[idx], angle_noise
                )
            ).sum() / wb.sum()
            mse = rollout_mse()
            phys = physics() if step % cfg.physics_every == 0 else torch.zeros((), dtype=DTYPE)
            loss = cfg.lambda_data * (nll + cfg.lambda_traj * mse) + cfg.lambda_physics * phys
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            sums += [float(loss.detach()), float(nll.detach()), float(mse.detach()), float(phys.detach())]
        sums /= steps_per_epoch
        v = val_nll()
        history.append(
            {"epoch": epoch, "loss": sums[0], "nll": sums[1], "traj_mse": sums[2], "physics": sums[3], "val_nll": v}
        )
        if bar is not None:
            bar.update(1)
            bar.set_postfix(nll=f"{sums[1]:.3f}", val=f"{v:.3f}")
        if log is not None:
            log(history[-1])
        if v < best[0] - 1e-4:
            best = (v, epoch, copy.deepcopy(model.state_dict()))
            bad = 0
        else:
            bad += 1
            if bad >= cfg.patience:
                stopped = True
                break
    if bar is not None:
        bar.close()
    model.load_state_dict(best[2])
    return TrainResult(
        model=model,
        history=history,
        best_epoch=best[1],
        stopped_early=stopped,
        wall_s=_time.perf_counter() - t0,
        split={"train_strides": train_ids.tolist(), "validation_strides": val_ids.tolist()},
        transition=transition,
        angle_noise_std=angle_noise if transition == "angles" else None,
    )


class _PriorModel:
    """A prior with the ``accel(x, u)`` interface of :class:`NeuralSDE`."""

    def __init__(self, prior: TwoLinkPrior) -> None:
        self.prior = prior

    def accel(self, x: Tensor, u: Tensor) -> Tensor:
        return self.prior(x, u)


def prior_as_model(prior: TwoLinkPrior) -> _PriorModel:
    """``prior`` behind the ``accel(x, u)`` interface the residual tools take."""
    return _PriorModel(prior)


def export(
    model: NeuralSDE,
    path: str | Path,
    *,
    valve: float,
    training: dict | None = None,
    description: str | Path | None = None,
) -> tuple[Path, Path]:
    """Write ``path`` (safetensors, float64) and the description ``fp-core`` reads
    (``description``, default ``path.with_suffix('.json')``)."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        k: v.detach().contiguous()
        for k, v in model.state_dict().items()
        if k.startswith("drift.") or k.startswith("diffusion.")
    }
    save_file(tensors, str(path), metadata={"format": "fpgait-neural-sde"})
    lin = lambda seq, name: [f"{name}.{i}" for i, m in enumerate(seq) if isinstance(m, nn.Linear)]  # noqa: E731
    desc = {
        "format": "fpgait-neural-sde",
        "version": 1,
        "inputs": INPUTS,
        "input_mean": model.mean.tolist(),
        "input_std": model.std.tolist(),
        "activation": "tanh",
        "drift": {"layers": lin(model.drift, "drift")},
        "diffusion": {"layers": lin(model.diffusion, "diffusion")},
        "drift_scale": model.drift_scale,
        "diffusion_scale": model.diffusion_scale,
        "gate_radius": model.gate_radius,
        "diffusion_gain": model.diffusion_gain,
        "valve": float(valve),
        "prior": model.prior.params,
        "training": training or {},
    }
    jpath = Path(description) if description is not None else path.with_suffix(".json")
    jpath.write_text(json.dumps(desc, indent=2))
    return path, jpath


def load(path: str | Path, description: str | Path | None = None) -> NeuralSDE:
    """Read an exported model back into PyTorch."""
    from safetensors.torch import load_file

    path = Path(path)
    desc = json.loads(Path(description or path.with_suffix(".json")).read_text())
    tensors = load_file(str(path))
    hidden = lambda name: [tensors[f"{p}.weight"].shape[0] for p in desc[name]["layers"][:-1]]  # noqa: E731
    m = NeuralSDE(
        TwoLinkPrior(desc["prior"]),
        desc["input_mean"],
        desc["input_std"],
        drift_hidden=hidden("drift"),
        diffusion_hidden=hidden("diffusion"),
        drift_scale=desc["drift_scale"],
        diffusion_scale=desc["diffusion_scale"],
        gate_radius=desc["gate_radius"],
        diffusion_gain=desc.get("diffusion_gain", (1.0, 1.0)),
    )
    state = m.state_dict()
    state.update({k: v.to(DTYPE) for k, v in tensors.items()})
    m.load_state_dict(state)
    return m


def simulate(
    model_accel: Callable[[Tensor, Tensor], Tensor],
    model_chol: Callable[[Tensor, Tensor], tuple[Tensor, Tensor, Tensor]],
    x0: Tensor,
    u: Tensor,
    t_end: float,
    dt: float,
    substeps: int,
    gen: torch.Generator,
    tau_c: float | None = None,
) -> Tensor:
    """Euler–Maruyama paths of ``d omega = a dt + B dW`` from ``x0`` ``(n, 4)``, valve
    ``u`` ``(n,)``: returns ``(steps + 1, n, 4)`` at the output interval ``dt``.

    With ``tau_c``, the noise is coloured as ``fpgait mc`` simulates it: the force
    ``B eta`` with ``eta`` an Ornstein–Uhlenbeck process, ``d eta = -eta / tau_c dt +
    dW / tau_c``, started stationary and advanced exactly (docs/method.md, "Coloured
    noise")."""
    h = dt / substeps
    steps = int(round(t_end / dt))
    x = x0.clone()
    out = [x.clone()]
    if tau_c is not None:
        rho = math.exp(-h / tau_c)
        s_eta = math.sqrt(0.5 / tau_c)
        eta = s_eta * torch.randn((len(x), 2), dtype=DTYPE, generator=gen)
    for _ in range(steps):
        for _ in range(substeps):
            e = torch.randn((len(x), 2), dtype=DTYPE, generator=gen)
            if tau_c is None:
                x = em_step(x, model_accel(x, u), model_chol(x, u), h, e)
            else:
                l11, l21, l22 = model_chol(x, u)
                f = torch.stack([l11 * eta[:, 0], l21 * eta[:, 0] + l22 * eta[:, 1]], dim=-1)
                x = torch.cat([x[:, :2] + x[:, 2:] * h, x[:, 2:] + (model_accel(x, u) + f) * h], dim=-1)
                eta = rho * eta + s_eta * math.sqrt(1 - rho * rho) * e
        out.append(x.clone())
    return torch.stack(out)


def prior_cholesky(
    prior: TwoLinkPrior, torque_std: Sequence[float]
) -> Callable[[Tensor, Tensor], tuple[Tensor, Tensor, Tensor]]:
    """``B = chol(2 D)`` of the pendulum's torque noise, as a function for :func:`simulate`."""

    def chol(x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        d = prior.diffusion(x, torque_std)
        l11 = torch.sqrt(2 * d[..., 0])
        l21 = 2 * d[..., 1] / l11
        l22 = torch.sqrt(torch.clamp(2 * d[..., 2] - l21 * l21, min=0.0))
        return l11, l21, l22

    return chol
