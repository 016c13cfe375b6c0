"""The likelihood of the measured angles under an identified swing-leg SDE, by an extended
Kalman filter over each swing (docs/identification.md, "The angle likelihood").

A gait lab measures angles; rates are either not recorded or come from gyroscopes. Here
the velocities (and, for coloured noise, the force) are *latent* states, so nothing
differentiated from the angles enters the likelihood. State and model:

* white: ``z = (theta, omega)``, ``d theta = omega dt``, ``d omega = a(x) dt + B dW``;
* coloured: ``z = (theta, omega, eta)``, ``d omega = (a(x) + B eta) dt``,
  ``d eta = -eta / tau_c dt + dW / tau_c`` (``B eta`` is the Ornstein–Uhlenbeck force of
  ``noise.kind = "colored"``, with the same intensity ``D = 1/2 B B^T``);
* observed: ``y_n = theta(t_n) + e_n``, ``e_n ~ N(0, diag(s_h^2, s_k^2))``, and with
  recorded rates (gyroscopes) also ``omega(t_n)`` with its own noise ``(r_h, r_k)``.

``a`` is the Neural SDE's drift and ``B = diag(g) B_net(x)`` its diffusion network with
per-joint gains ``g``. Over one sampling interval ``h`` the filter moves ``(theta, omega)``
with the transition ``A = I + h F + h^2/2 F^2`` of the drift's Jacobian ``F`` (the
network's exactly, by forward-mode differentiation; the pendulum prior's by central
differences), the mean by the same second-order Taylor step, ``theta + h omega + h^2/2
a`` and ``omega + h a + h^2/2 J (omega, a)`` (for an affine drift exactly ``A z +
const``, so mean and covariance move alike, and the drift is evaluated once per step),
and adds the step's noise: integrated white noise, ``[[G h^3/3, G h^2/2], [G h^2/2, G
h]]``, ``G = B B^T``; or, coloured, ``eta`` decays exactly to ``rho eta``,
``rho = exp(-h / tau_c)``, its force ``B eta`` pushes ``theta`` and ``omega`` by its exact
integrals over the step (``c2 B eta`` and ``c1 B eta + h^2/2 J_omega B eta``,
``c1 = tau_c (1 - rho)``, ``c2 = tau_c (h - c1)``), and the innovation is the
Ornstein–Uhlenbeck one, ``(1 - rho^2) / (2 tau_c) I``, with what it does to the
velocities within the step, ``Cov(omega) = G c_ww``, ``Cov(omega, eta) = B c_we``,
``c_ww = h - 2 tau_c (1 - rho) + tau_c (1 - rho^2) / 2``,
``c_we = (1 - rho) - (1 - rho^2) / 2`` (without these the fitted intensity came out
23 % high at ``h / tau_c = 1/4``). It updates with each sample in Joseph form. The
log-likelihood is the sum of the innovations' Gaussian densities (the prediction-error
decomposition; A. C. Harvey, *Forecasting, Structural Time Series
Models and the Kalman Filter*, 1989, §3.4), first order in the nonlinearity.

:func:`fit` maximizes it jointly in the drift network's weights and the noise
parameters ``(g_h, g_k, s_h, s_k[, tau_c])``, full batch over the strides (Adam): the
drift and the noise are identified together, from angles alone.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .._extras import require

torch = require("torch", "fpgait.identify.kalman")
from .neural_sde import central_jacobian, difference_rows  # noqa: E402

DTYPE = torch.float64


@dataclass
class Strides:
    """Swing strides padded to one length: observations ``y`` ``(B, m, k)`` (the angles,
    and the rates when ``k = 4``), the valve ``(B,)``, a mask of real samples ``(B, m)``,
    the first state ``(B, 4)`` (angles and rates as read), and the sampling interval."""

    y: object
    u: object
    mask: object
    x0: object
    h: float
    ids: list = field(default_factory=list)


def strides_of(tel, ids, rates: bool | None = None) -> Strides:
    """:class:`Strides` of the swing segments ``ids`` of ``tel`` (uniform sampling);
    ``rates``: observe the rates too (default: when they were recorded)."""
    if rates is None:
        rates = tel.velocity_source == "recorded"
    k = 4 if rates else 2
    segs = []
    for s in ids:
        idx = np.flatnonzero(tel.stride == s)
        if len(idx) >= 5:
            segs.append((int(s), idx))
    if not segs:
        raise ValueError("no stride with at least 5 swing samples")
    h = float(np.median([np.median(np.diff(tel.time[i])) for _, i in segs]))
    m = max(len(i) for _, i in segs)
    y = np.zeros((len(segs), m, k))
    mask = np.zeros((len(segs), m), bool)
    for b, (_, idx) in enumerate(segs):
        y[b, : len(idx)] = tel.states[idx, :k]
        y[b, len(idx) :] = tel.states[idx[-1], :k]
        mask[b, : len(idx)] = True
    u = np.array([tel.valve[i[0]] for _, i in segs])
    x0 = np.stack([tel.states[i[0]] for _, i in segs])
    T = lambda a: torch.as_tensor(a, dtype=DTYPE)  # noqa: E731
    return Strides(T(y), T(u), torch.as_tensor(mask), T(x0), h, [s for s, _ in segs])


@dataclass
class NoiseParams:
    """What :func:`fit` estimates besides the drift: the diffusion gains, the angle
    sensor's noise (rad), the correlation time (s; None = white), and the rate sensor's
    noise (rad/s; when rates are observed)."""

    gain: list
    sensor_std: list
    tau_c: float | None
    rate_std: list | None = None
    loglik: float = math.nan
    loglik_per_sample: float = math.nan


def _linearization(model, u, eps=1e-5):
    """The function of the states that gives ``a(x)`` ``(B, 2)``, ``da/dx`` ``(B, 2, 4)``
    and the Cholesky factor of ``B`` at each step: the model's own
    (:meth:`NeuralSDE.linearization`, exact for the network), else the Jacobian by
    central differences."""
    if hasattr(model, "linearization"):
        return model.linearization(u, eps)
    rows_u = difference_rows(u)

    def terms(x):
        a, jac = central_jacobian(model.accel, x, u, eps, rows_u=rows_u)
        return a, jac, model.cholesky(x, u)

    return terms


def loglik(model, st: Strides, gain, sensor_std, tau_c=None, start_std=None, per_stride: bool = False, rate_std=None):
    """Log-likelihood of ``st``'s observations (module doc); tensors ``gain`` ``(2,)``,
    ``sensor_std`` ``(2,)``, ``tau_c`` (scalar or None), ``rate_std`` ``(2,)`` (with
    observed rates) may carry gradients.
    ``start_std``: the uncertainty of the first state's rates (rad/s; default 0.3).
    ``model.diffusion_gain`` must be 1 (``gain`` is applied here).

    Each step is a few dozen tensor operations on the whole batch of strides, and their
    count more than their size sets the cost (about 0.1 ms each, forward and backward,
    on one 2 GHz Xeon core): the matrices are built by concatenating blocks rather than
    by indexed assignment, the 2 x 2 innovation covariance is inverted in closed form,
    and the drift is evaluated once per step (the Taylor step needs no second point)."""
    colored = tau_c is not None
    d = 6 if colored else 4
    bsz, m, k_obs = st.y.shape
    h = st.h
    z = st.x0
    if colored:
        z = torch.cat([z, torch.zeros(bsz, 2, dtype=DTYPE)], dim=1)
    if k_obs == 4:
        sv = rate_std
    else:
        sv = torch.as_tensor(start_std if start_std is not None else [0.3, 0.3], dtype=DTYPE)
    p0 = torch.cat([sensor_std**2, sv**2] + ([(0.5 / tau_c) * torch.ones(2, dtype=DTYPE)] if colored else []))
    P = torch.diag_embed(p0.expand(bsz, d))
    r = sensor_std**2 if k_obs == 2 else torch.cat([sensor_std**2, rate_std**2])  # diag of R
    R = torch.diag(r)
    eye = torch.eye(d, dtype=DTYPE)
    zeros2 = torch.zeros(bsz, 2, 2, dtype=DTYPE)
    eye4 = torch.eye(4, dtype=DTYPE)
    # F's first rows, d theta / dt = omega: (0 I).
    top = eye4[2:4].expand(bsz, 2, 4)
    log_2pi = k_obs * math.log(2 * math.pi)
    if colored:
        rho = torch.exp(-h / tau_c)
        q_eta = (1 - rho * rho) * 0.5 / tau_c
        c_ww = h - 2 * (1 - rho) * tau_c + (1 - rho * rho) * 0.5 * tau_c
        c_we = (1 - rho) - 0.5 * (1 - rho * rho)
        # int_0^h e^{-s/tau} ds and int_0^h int_0^s e^{-r/tau} dr ds: the force's push on
        # omega and theta over a step.
        c1 = tau_c * (1 - rho)
        c2 = tau_c * (h - c1)
        rho_block = (rho * torch.eye(2, dtype=DTYPE)).expand(bsz, 2, 2)
        q_eta_block = (q_eta * torch.eye(2, dtype=DTYPE)).expand(bsz, 2, 2)
        zeros24 = torch.zeros(bsz, 2, 4, dtype=DTYPE)
    else:
        w = torch.tensor([[h**3 / 3, h**2 / 2], [h**2 / 2, h]], dtype=DTYPE)
        q_weights = torch.kron(w, torch.ones(2, 2, dtype=DTYPE))  # integrated white noise
    if k_obs == 2:
        adj_sign = torch.tensor([[1.0, -1.0], [-1.0, 1.0]], dtype=DTYPE)
    total = torch.zeros(bsz, dtype=DTYPE)
    no_ll = torch.zeros(bsz, dtype=DTYPE)
    no_gain = torch.zeros(bsz, d, d - k_obs, dtype=DTYPE)  # K's columns beyond H's
    terms = _linearization(model, st.u)
    for n in range(1, m):
        x = z[:, :4]
        a, jac, (l11, l21, l22) = terms(x)
        l11, l21, l22 = gain[0] * l11, gain[1] * l21, gain[1] * l22
        # F: the Jacobian of (theta, omega)'s drift; their transition A = I + h F + h^2/2 F^2.
        F = torch.cat([top, jac], dim=1)
        A = torch.baddbmm(eye4 + h * F, F, F, alpha=0.5 * h * h)
        if colored:
            # The force B eta: it decays exactly (rho), and its push over the step on
            # theta and omega is c2 B eta and c1 B eta + h^2/2 J_omega B eta.
            Lm = torch.stack([l11, torch.zeros_like(l11), l21, l22], dim=-1).view(bsz, 2, 2)
            push = torch.cat([c2 * Lm, c1 * Lm + (0.5 * h * h) * torch.bmm(jac[:, :, 2:], Lm)], dim=1)
            A = torch.cat([torch.cat([A, push], dim=2), torch.cat([zeros24, rho_block], dim=2)], dim=1)
            # The step's innovation: eta's, and what it does to omega within the step,
            # exactly for the linear part (omega_inn = L int (1 - e^{-(h-s)/tau}) dW).
            LLt = torch.bmm(Lm, Lm.transpose(1, 2))
            Q = torch.cat(
                [
                    torch.zeros(bsz, 2, d, dtype=DTYPE),
                    torch.cat([zeros2, LLt * c_ww, Lm * c_we], dim=2),
                    torch.cat([zeros2, Lm.transpose(1, 2) * c_we, q_eta_block], dim=2),
                ],
                dim=1,
            )
            force = (Lm @ z[:, 4:6].unsqueeze(-1)).squeeze(-1)  # B eta
        else:
            G = torch.stack([l11 * l11, l11 * l21, l11 * l21, l21 * l21 + l22 * l22], dim=-1).view(bsz, 2, 2)
            Q = G.repeat(1, 2, 2) * q_weights
        # The mean: the second-order Taylor step of the drift, theta + h omega + h^2/2 a
        # and omega + h a + h^2/2 da/dt with da/dt = J (omega, a + B eta), plus the
        # force's push; for an affine drift exactly A z + const, so the mean and the
        # covariance move with the same transition.
        da = (jac @ torch.cat([x[:, 2:], a + force if colored else a], dim=1).unsqueeze(-1)).squeeze(-1)
        theta = x[:, :2] + h * x[:, 2:] + (0.5 * h * h) * a
        omega = x[:, 2:] + h * a + (0.5 * h * h) * da
        if colored:
            z = torch.cat([theta + c2 * force, omega + c1 * force, rho * z[:, 4:6]], dim=1)
        else:
            z = torch.cat([theta, omega], dim=1)
        P = torch.baddbmm(Q, torch.bmm(A, P), A.transpose(1, 2))
        v = st.y[:, n] - z[:, :k_obs]
        S = P[:, :k_obs, :k_obs] + R
        if k_obs == 2:
            det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
            Sinv = S.flip(1, 2).transpose(1, 2) * adj_sign / det.view(-1, 1, 1)
            logdet = torch.log(det)
        else:
            Sinv = torch.linalg.inv(S)
            logdet = torch.logdet(S)
        Sv = (Sinv * v.unsqueeze(1)).sum(-1)
        ll = -0.5 * ((v * Sv).sum(-1) + logdet + log_2pi)
        live = st.mask[:, n]
        total = total + torch.where(live, ll, no_ll)
        z_new = z + (P[:, :, :k_obs] * Sv.unsqueeze(1)).sum(-1)
        K = torch.bmm(P[:, :, :k_obs], Sinv)
        # Joseph form: (I - K H) P (I - K H)^T + K R K^T, H = (I 0).
        IKH = eye - torch.cat([K, no_gain], dim=2)
        P_new = torch.baddbmm(torch.bmm(K * r, K.transpose(1, 2)), torch.bmm(IKH, P), IKH.transpose(1, 2))
        z = torch.where(live.unsqueeze(-1), z_new, z)
        P = torch.where(live.view(-1, 1, 1), P_new, P)
    return total if per_stride else total.sum()


def fit(
    model,
    st: Strides,
    *,
    colored: bool,
    steps: int = 60,
    lr_drift: float = 1e-3,
    lr_noise: float = 0.05,
    start: NoiseParams | None = None,
    train_drift: bool = True,
    start_std=None,
    progress=None,
    monitor: Strides | None = None,
    monitor_every: int = 10,
):
    """Maximize :func:`loglik` over the noise parameters, and over the drift network too
    unless ``train_drift`` is False; returns ``(model, NoiseParams)`` with a copy of
    ``model`` (its ``diffusion_gain`` set to the fitted gains). With the drift: ``steps``
    of full-batch Adam, keeping the iterate with the best likelihood of ``monitor``
    (held-out strides, every ``monitor_every`` steps; of the fitted strides without it);
    noise only: L-BFGS with a strong-Wolfe line search (at most ``steps`` evaluations)."""
    model = copy.deepcopy(model)
    model.diffusion_gain = [1.0, 1.0]
    drift = list(model.drift.parameters())
    # Only the drift network is fitted here (the gains scale the diffusion network):
    # the others' weights need no gradients.
    fitted = {id(q) for q in drift}
    others = [q for q in model.parameters() if q.requires_grad and id(q) not in fitted]
    for q in others:
        q.requires_grad_(False)
    rates = st.y.shape[2] == 4
    lo_tau, hi_tau = math.log(st.h / 2), math.log(1.0)
    g0 = start.gain if start is not None else [1.0, 1.0]
    s0 = start.sensor_std if start is not None else [math.radians(0.3)] * 2
    r0 = (start.rate_std if start is not None and start.rate_std else [0.02, 0.02]) if rates else None
    t0 = (start.tau_c if start is not None and start.tau_c else 4 * st.h) if colored else None
    p = {
        "log_g": torch.tensor(np.log(g0), dtype=DTYPE, requires_grad=True),
        "log_s": torch.tensor(np.log(s0), dtype=DTYPE, requires_grad=True),
    }
    if rates:
        p["log_r"] = torch.tensor(np.log(r0), dtype=DTYPE, requires_grad=True)
    if colored:
        p["log_tau"] = torch.tensor(math.log(t0), dtype=DTYPE, requires_grad=True)
    n_obs = float((st.mask[:, 1:]).sum()) * st.y.shape[2]
    best = [-math.inf, None, None]
    # Bounds on the log-parameters, so that a line search's trial step cannot make the
    # filter singular: gains 1e-3..1e3, noise 1e-6..0.1 rad and 1e-5..10 rad/s.
    bounds = {"log_g": (-6.9, 6.9), "log_s": (-13.8, -2.3), "log_r": (-11.5, 2.3)}

    def val(p, k):
        return p[k].clamp(*bounds[k]).exp()

    def _ll(p, strides=st):
        tau = p["log_tau"].clamp(lo_tau, hi_tau).exp() if colored else None
        return loglik(
            model,
            strides,
            val(p, "log_g"),
            val(p, "log_s"),
            tau,
            start_std,
            rate_std=val(p, "log_r") if rates else None,
        )

    def evaluate():
        ll = _ll(p)
        v = float(ll.detach())
        if v > best[0]:
            best[:] = [v, {k: t.detach().clone() for k, t in p.items()}, [q.detach().clone() for q in drift]]
        return ll

    if train_drift:
        opt = torch.optim.Adam([{"params": list(p.values()), "lr": lr_noise}, {"params": drift, "lr": lr_drift}])
        watch = [-math.inf]
        for step in range(steps + 1):
            if monitor is not None and step % monitor_every == 0:
                with torch.no_grad():
                    v = float(_ll(p, monitor))
                if v > watch[0]:
                    watch[0] = v
                    best[1:] = [{k: t.detach().clone() for k, t in p.items()}, [q.detach().clone() for q in drift]]
                    best[0] = math.nan  # the fitted strides' likelihood of this iterate, set below
            if step == steps:
                break
            opt.zero_grad()
            ll = evaluate() if monitor is None else _ll(p)
            (-ll / n_obs).backward()
            opt.step()
            if progress is not None:
                progress(step, float(ll.detach()) / n_obs)
    else:
        for q in drift:
            q.requires_grad_(False)
        opt = torch.optim.LBFGS(list(p.values()), lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = -evaluate() / n_obs
            loss.backward()
            return loss

        opt.step(closure)
        for q in drift:
            q.requires_grad_(True)
    with torch.no_grad():
        for q, b in zip(drift, best[2]):
            q.copy_(b)
        bp = best[1]
        if not math.isfinite(best[0]):
            best[0] = float(_ll(bp))
    params = NoiseParams(
        gain=[float(v) for v in val(bp, "log_g")],
        sensor_std=[float(v) for v in val(bp, "log_s")],
        tau_c=float(bp["log_tau"].clamp(lo_tau, hi_tau).exp()) if colored else None,
        rate_std=[float(v) for v in val(bp, "log_r")] if rates else None,
        loglik=best[0],
        loglik_per_sample=best[0] / n_obs,
    )
    model.diffusion_gain = params.gain
    for q in others:
        q.requires_grad_(True)
    return model, params


def likelihood_ratio_test(white: NoiseParams, colored: NoiseParams, h: float, alpha: float = 0.01) -> dict:
    """Coloured vs white: ``LR = 2 (l_c - l_w)``; ``tau_c = 0`` is on the boundary, so
    under white noise ``LR`` is asymptotically ``1/2 chi2_0 + 1/2 chi2_1`` (S. G. Self,
    K.-Y. Liang, J. Am. Stat. Assoc. 82 (1987) 605–610). Coloured needs ``p < alpha`` and
    ``tau_c`` of at least the sampling interval (a shorter correlation is white on the
    data's time scale)."""
    from .whiteness import chi2_sf

    lr = max(0.0, 2.0 * (colored.loglik - white.loglik))
    p = 0.5 * chi2_sf(lr, 1) if lr > 0 else 1.0
    chosen = "colored" if (p < alpha and colored.tau_c >= h) else "white"
    if chosen == "colored":
        verdict = (
            f"coloured noise: tau_c = {colored.tau_c * 1e3:.1f} ms, likelihood ratio {lr:.1f} over white (p = {p:.1e})"
        )
    elif p < alpha:
        verdict = f"white noise: the fitted tau_c = {colored.tau_c * 1e3:.2g} ms is below the sampling interval"
    else:
        verdict = f"white noise: coloured is not significantly better (likelihood ratio {lr:.2f}, p = {p:.2g})"
    return {"likelihood_ratio": lr, "p_value": p, "alpha": alpha, "kind": chosen, "verdict": verdict}


#: Held-out strides needed to fit the noise on them (else the training strides are used).
MIN_HELD_OUT = 10


def identify_noise(model, tel, train_ids, val_ids, *, refine_steps: int = 120, lbfgs_steps: int = 40):
    """The noise of ``model`` (a trained :class:`NeuralSDE`) from the telemetry, by the
    likelihood of the measurements (module doc):

    1. without recorded rates, the drift is refined on the training strides under white
       noise (Adam, ``refine_steps``, first the noise parameters alone by L-BFGS), keeping
       the iterate with the best likelihood of the held-out strides ``val_ids`` (when at
       least :data:`MIN_HELD_OUT`): the one-step fit of differentiated rates leaves drift
       error that would otherwise be taken for noise, and the held-out strides stop the
       drift from fitting the training strides' noise. Under white noise, because a
       coloured force with a free correlation time can mimic a smooth drift error:
       fitted together, the force takes over the drift (a free ``tau_c`` and a free
       drift are not identifiable from half-second swings);
    2. with that drift fixed, white and coloured noise are fitted on all strides
       (L-BFGS; coloured from two starting correlation times);
    3. :func:`likelihood_ratio_test` chooses.

    Returns ``(model, record)``: a copy of the model with the refined drift (diffusion
    gain 1) and the fits and the test."""
    from .sensors import angle_noise_std

    rates = tel.velocity_source == "recorded"
    st = strides_of(tel, train_ids)
    held_out = len(val_ids) >= MIN_HELD_OUT
    sv = strides_of(tel, val_ids) if held_out else None
    sf = strides_of(tel, list(train_ids) + list(val_ids))
    s0 = angle_noise_std(model, tel, train_ids)
    start = NoiseParams([1.0, 1.0], [s0, s0], None, [0.02, 0.02] if rates else None)
    m = model
    refined = False
    if not rates and refine_steps > 0:
        m, w0 = fit(m, st, colored=False, steps=lbfgs_steps, start=start, train_drift=False)
        m, start = fit(m, st, colored=False, steps=refine_steps, start=w0, train_drift=True, monitor=sv)
        refined = True
    m, white = fit(m, sf, colored=False, steps=lbfgs_steps, start=start, train_drift=False)
    colored = None
    for tau0 in (3 * sf.h, 10 * sf.h):
        _, c = fit(
            m,
            sf,
            colored=True,
            steps=lbfgs_steps,
            start=NoiseParams(white.gain, white.sensor_std, tau0, white.rate_std),
            train_drift=False,
        )
        if colored is None or c.loglik > colored.loglik:
            colored = c
    test = likelihood_ratio_test(white, colored, sf.h)
    if rates:
        # With recorded rates the first fit's one-step likelihood already estimates the
        # white intensity (within 1.5 % on synthetic telemetry, where this filter's white
        # gains came out 2-4 % low): keep it, and the coloured gains relative to it.
        colored.gain = [c / w for c, w in zip(colored.gain, white.gain)]
        white.gain = [1.0, 1.0]
    m.diffusion_gain = [1.0, 1.0]
    record = {
        "estimator": "extended Kalman filter likelihood of the measured "
        + ("angles and rates" if rates else "angles")
        + ("; drift refined under white noise on the training strides" if refined else "; drift as trained")
        + ("; refinement stopped at the best held-out likelihood" if refined and held_out else "")
        + "; noise fitted on all strides",
        "noise_strides": len(sf.ids),
        "white": {**asdict(white)},
        "colored": {**asdict(colored)},
        **test,
    }
    return m, record
