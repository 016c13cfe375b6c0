"""The angle likelihood's extended Kalman filter against the exact Gaussian likelihood.

For an affine drift ``a = J1 theta + J2 omega + c`` and a constant diffusion the filter's
discrete model is linear and Gaussian: the mean moves by Heun's method, which for an
affine drift is ``A z + b`` with ``A = I + h F + h^2/2 F^2`` (the filter's covariance
transition), and the step's noise is the integrated white noise. Its likelihood is then
that of one multivariate normal over all of a stride's observations, which SciPy
evaluates here from the stacked means and covariances, with no filtering at all."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
stats = pytest.importorskip("scipy.stats")

from fpgait.identify import kalman  # noqa: E402

DT = torch.float64
H_STEP = 0.01
J = np.array([[-9.0, 1.5, -0.4, 0.1], [2.0, -16.0, 0.3, -0.9]])  # d a / d (theta, omega)
C = np.array([0.7, -1.2])
L = np.array([[1.1, 0.0], [0.4, 0.8]])  # B, lower triangular


class Affine:
    """``accel = J x + c`` (the valve ignored), ``B = L``: the interface the filter uses."""

    def accel(self, x, u):
        return x @ torch.as_tensor(J.T) + torch.as_tensor(C)

    def cholesky(self, x, u):
        one = torch.ones(x.shape[0], dtype=DT)
        return L[0, 0] * one, L[1, 0] * one, L[1, 1] * one


def exact_loglik(y, x0, length, sensor_std, start_var, rate_std=None, tau=None):
    """The log-density of ``y[1:length]`` under the filter's linear Gaussian model."""
    A, b, Q = discrete_model(tau)
    d = len(b)
    k = y.shape[1]
    Hm = np.eye(d)[:k]
    R = np.diag(np.concatenate([np.square(sensor_std), np.square(rate_std)]) if k == 4 else np.square(sensor_std))
    n = length - 1
    means, covs = [], []
    p0 = np.concatenate([np.square(sensor_std), start_var] + ([np.full(2, 0.5 / tau)] if tau else []))
    m, P = np.concatenate([x0, np.zeros(d - 4)]), np.diag(p0)
    for _ in range(n):
        m, P = A @ m + b, A @ P @ A.T + Q
        means.append(m)
        covs.append(P)
    # Cov(z_i, z_j) = A^(i-j) P_j for i >= j.
    big = np.zeros((n * k, n * k))
    for j in range(n):
        block = covs[j]
        for i in range(j, n):
            c = Hm @ block @ Hm.T
            big[i * k : (i + 1) * k, j * k : (j + 1) * k] = c
            big[j * k : (j + 1) * k, i * k : (i + 1) * k] = c.T
            block = A @ block
    big += np.kron(np.eye(n), R)
    mean = np.concatenate([Hm @ m for m in means])
    return stats.multivariate_normal(mean, big).logpdf(y[1:length].ravel())


def discrete_model(tau=None):
    """The filter's ``A``, ``b``, ``Q`` for the affine model (module doc); with ``tau``
    the coloured state ``(theta, omega, eta)``: the force ``L eta`` pushes theta and
    omega by its exact integrals over the step, ``eta`` decays by ``rho``, and the
    innovation is the Ornstein–Uhlenbeck one with its effect on omega."""
    h = H_STEP
    F = np.zeros((4, 4))
    F[0, 2] = F[1, 3] = 1.0
    F[2:] = J
    A = np.eye(4) + h * F + 0.5 * h * h * F @ F
    b = np.concatenate([0.5 * h * h * C, h * C + 0.5 * h * h * J[:, 2:] @ C])
    G = L @ L.T
    if tau is None:
        return A, b, np.block([[G * h**3 / 3, G * h**2 / 2], [G * h**2 / 2, G * h]])
    rho = np.exp(-h / tau)
    c1 = tau * (1 - rho)  # int_0^h e^{-s/tau} ds
    c2 = tau * (h - c1)  # int_0^h int_0^s e^{-r/tau} dr ds
    c_ww = h - 2 * (1 - rho) * tau + (1 - rho * rho) * 0.5 * tau
    c_we = (1 - rho) - 0.5 * (1 - rho * rho)
    push = np.vstack([c2 * L, c1 * L + 0.5 * h * h * J[:, 2:] @ L])
    A6 = np.block([[A, push], [np.zeros((2, 4)), rho * np.eye(2)]])
    z2 = np.zeros((2, 2))
    Q6 = np.block(
        [
            [z2, z2, z2],
            [z2, G * c_ww, L * c_we],
            [z2, L.T * c_we, (1 - rho * rho) * 0.5 / tau * np.eye(2)],
        ]
    )
    return A6, np.concatenate([b, [0.0, 0.0]]), Q6


def strides(k, lengths, seed, sensor_std=(0.004, 0.006), rate_std=(0.05, 0.08), tau=None):
    """Strides simulated from the discrete model, observed with the sensors' noise."""
    rng = np.random.default_rng(seed)
    A, b, Q = discrete_model(tau)
    noise = np.concatenate([sensor_std, rate_std])[:k]
    m = max(lengths)
    y = np.zeros((len(lengths), m, k))
    mask = np.zeros((len(lengths), m), bool)
    x0 = np.zeros((len(lengths), 4))
    for i, n in enumerate(lengths):
        x = np.concatenate([[0.3, 0.8, 1.0, -2.0] + rng.normal(0.0, 0.1, 4), rng.normal(0.0, 1.0, len(b) - 4)])
        # The first state as read: the first sample's angles (and rates), else rates off
        # by about the filter's default start_std.
        x0[i, 2:] = x[2:4] + rng.normal(0.0, 0.3, 2)
        for j in range(n):
            y[i, j] = x[:k] + rng.normal(0.0, noise)
            x = A @ x + b + rng.multivariate_normal(np.zeros(len(b)), Q)
        mask[i, :n] = True
        y[i, n:] = y[i, n - 1]
        x0[i, :k] = y[i, 0]
    T = lambda a: torch.as_tensor(a, dtype=DT)  # noqa: E731
    st = kalman.Strides(T(y), T(np.full(len(lengths), 0.5)), torch.as_tensor(mask), T(x0), H_STEP)
    return st, y, x0


@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("tau", [None, 0.03])
def test_filter_is_the_exact_gaussian_likelihood(k, tau):
    lengths = [14, 9, 14]
    st, y, x0 = strides(k, lengths, seed=k, tau=tau)
    s = np.array([0.004, 0.006])
    r = np.array([0.05, 0.08]) if k == 4 else None
    start = np.array([0.3, 0.3])
    got = kalman.loglik(
        Affine(),
        st,
        torch.ones(2, dtype=DT),
        torch.as_tensor(s),
        torch.tensor(tau, dtype=DT) if tau else None,
        per_stride=True,
        rate_std=torch.as_tensor(r) if r is not None else None,
    ).numpy()
    want = [
        exact_loglik(y[i], x0[i], n, s, np.square(r if r is not None else start), rate_std=r, tau=tau)
        for i, n in enumerate(lengths)
    ]
    np.testing.assert_allclose(got, want, rtol=5e-13)  # measured: 6.6e-14 at most


def test_gain_scales_the_diffusion():
    """``gain`` multiplies ``B`` row by row (hip, knee): the same as a model whose
    Cholesky factor is scaled."""
    st, _, _ = strides(2, [12, 12], seed=5)
    s = torch.tensor([0.004, 0.006], dtype=DT)
    g = torch.tensor([1.7, 0.6], dtype=DT)

    class Scaled(Affine):
        def cholesky(self, x, u):
            a, b, c = super().cholesky(x, u)
            return 1.7 * a, 0.6 * b, 0.6 * c

    np.testing.assert_allclose(
        float(kalman.loglik(Affine(), st, g, s)),
        float(kalman.loglik(Scaled(), st, torch.ones(2, dtype=DT), s)),
        rtol=1e-13,
    )


def test_network_jacobian_is_autograds():
    """:meth:`NeuralSDE.accel_and_jacobian` (forward-mode through the network, central
    differences of the pendulum prior) against PyTorch's reverse-mode Jacobian of
    ``accel``, on states inside and beyond the gate's radius, and its gradient in the
    drift weights (what the filter's fit differentiates)."""
    from fpgait.identify import neural_sde, synth

    prior = neural_sde.TwoLinkPrior(synth.resolve_two_link(synth.TRUTH_TOML)["model"])
    mean, std = [0.3, 0.6, 0.5, -1.0, 0.5], [0.2, 0.3, 2.0, 4.0, 0.2]
    torch.manual_seed(4)
    m = neural_sde.NeuralSDE(prior, mean, std, drift_hidden=(16, 12))
    with torch.no_grad():
        m.drift[-1].weight.normal_(0.0, 0.3)  # a network that corrects the prior
    gen = torch.Generator().manual_seed(1)
    z = torch.randn(40, 5, dtype=DT, generator=gen) * 2.5  # 28 of 40 beyond the radius 3
    x = z[:, :4] * torch.as_tensor(std[:4], dtype=DT) + torch.as_tensor(mean[:4], dtype=DT)
    u = z[:, 4] * std[4] + mean[4]
    assert 5 < int((z.abs() > m.gate_radius).any(-1).sum()) < 35
    assert int((z[:, 4].abs() > m.gate_radius).sum()) > 0  # the valve's share of the gate
    a, jac = m.accel_and_jacobian(x, u)

    def jacobian(i, **kw):
        return torch.autograd.functional.jacobian(lambda v: m.accel(v[None], u[i : i + 1])[0], x[i], **kw)

    want = torch.stack([jacobian(i) for i in range(len(x))])
    np.testing.assert_array_equal(a.detach().numpy(), m.accel(x, u).detach().numpy())
    scale = float(want.abs().max())
    np.testing.assert_allclose(jac.detach().numpy(), want.numpy(), rtol=0, atol=5e-10 * scale)  # measured: 1.2e-10

    def weight_grad(j):
        w = torch.linspace(-1, 1, j.numel(), dtype=DT).view_as(j)
        return torch.autograd.grad((j * w).sum(), list(m.drift.parameters()))

    g_fast = weight_grad(jac)
    g_ref = weight_grad(torch.stack([jacobian(i, create_graph=True) for i in range(len(x))]))
    for p, q in zip(g_fast, g_ref):
        # The prior has no weights: exact but for rounding (measured: 1e-15).
        np.testing.assert_allclose(p.numpy(), q.numpy(), rtol=0, atol=1e-13 * float(q.abs().max()))
