"""Specifications of pilco_casadi.moments: exact Gaussian-input moments against Monte Carlo,
quadrature and finite differences."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pilco_casadi import moments as mo
from pilco_casadi.gp import kernel_factors

# Monte Carlo comparisons allow K_SE standard errors, each estimated from the samples themselves
# (std of the per-sample statistic / sqrt(N)). With about 40 compared entries per test, the chance of a
# false alarm at 5 standard errors is below 40 * 5.7e-7 ~ 2e-5 (and the seeds are fixed).
K_SE = 5.0
N_MC = 1_000_000


def random_covariance(rng: np.random.Generator, D: int, lo: float, hi: float) -> np.ndarray:
    """A full covariance Q diag(eig) Q^T with a random rotation Q and eigenvalues in [lo, hi]."""
    Q, R = np.linalg.qr(rng.standard_normal((D, D)))
    Q = Q * np.sign(np.diag(R))
    eig = rng.uniform(lo, hi, D)
    s = (Q * eig) @ Q.T
    return 0.5 * (s + s.T)


def assert_within_se(estimate: np.ndarray, se: np.ndarray, exact: np.ndarray, what: str) -> None:
    # The absolute floor 1e-12 only covers entries whose sample standard error is exactly zero.
    err = np.abs(np.asarray(estimate) - np.asarray(exact))
    bound = K_SE * np.asarray(se) + 1e-12
    worst = np.max(err / bound)
    assert np.all(err <= bound), f"{what}: worst error is {worst:.2f} x the allowed {K_SE} standard errors"


def mc_moments(x: np.ndarray, y: np.ndarray, extra_var: np.ndarray | None = None):
    """Sample moments of y (N, k) and cov[x, y], with their standard errors.

    ``extra_var`` (N, k) adds the per-sample conditional variance to the diagonal of the covariance
    (law of total variance). Returns (M, seM, S, seS, C, seC).
    """
    N = x.shape[0]
    M = y.mean(0)
    dy = y - M
    dx = x - x.mean(0)
    seM = y.std(0) / np.sqrt(N)
    k = y.shape[1]
    S = np.empty((k, k))
    seS = np.empty((k, k))
    for a in range(k):
        for b in range(a, k):
            g = dy[:, a] * dy[:, b]
            if a == b and extra_var is not None:
                g = g + extra_var[:, a]
            S[a, b] = S[b, a] = g.mean()
            seS[a, b] = seS[b, a] = g.std() / np.sqrt(N)
    C = np.empty((x.shape[1], k))
    seC = np.empty_like(C)
    for i in range(x.shape[1]):
        g = dx[:, i : i + 1] * dy
        C[i] = g.mean(0)
        seC[i] = g.std(0) / np.sqrt(N)
    return M, seM, S, seS, C, seC


def gp_problem(rng: np.random.Generator, n: int, D: int, E: int):
    """Training data from smooth functions, hyperparameters of a moderately wiggly GP."""
    X = rng.uniform(-1.5, 1.5, (n, D))
    W = rng.standard_normal((D, E))
    Y = np.sin(X @ W) + 0.3 * np.cos(2.0 * X[:, :1]) + 0.05 * rng.standard_normal((n, E))
    log_hyp = np.column_stack(
        [
            np.log(rng.uniform(0.6, 1.5, (E, D))),
            np.log(rng.uniform(0.7, 1.3, E)),
            np.log(rng.uniform(0.05, 0.2, E)),
        ]
    )
    return X, Y, log_hyp


def gp_posterior(x: np.ndarray, X: np.ndarray, log_hyp: np.ndarray, beta: np.ndarray, iK: np.ndarray):
    """Posterior mean (N, E) and latent variance (N, E) of the GP at deterministic inputs x (N, D)."""
    D = X.shape[1]
    E = beta.shape[1]
    mean = np.empty((x.shape[0], E))
    var = np.empty((x.shape[0], E))
    for a in range(E):
        il = np.exp(-log_hyp[a, :D])
        A = x * il
        B = X * il
        k = A @ B.T  # built in place: log k = 2 log alpha - |A_i - B_j|^2 / 2
        k -= 0.5 * np.sum(A**2, 1)[:, None]
        k -= (0.5 * np.sum(B**2, 1) - 2.0 * log_hyp[a, D])[None, :]
        np.exp(k, out=k)
        mean[:, a] = k @ beta[:, a]
        var[:, a] = np.exp(2.0 * log_hyp[a, D]) - np.einsum("ij,ij->i", k @ iK[a], k)
    return mean, var


# ------------------------------------------------------------------------------------------------
# GP block
# ------------------------------------------------------------------------------------------------


def test_gp_moments_match_monte_carlo():
    # Cart-pole GP sizes (D = 6 inputs, E = 4 outputs); n = 40 keeps the 1e6 posterior evaluations fast.
    rng = np.random.default_rng(20261214)
    n, D, E = 40, 6, 4
    X, Y, log_hyp = gp_problem(rng, n, D, E)
    m = rng.uniform(-0.5, 0.5, D)
    s = random_covariance(rng, D, 0.05, 0.6)
    M, S, C = mo.gp_predict(X, Y, log_hyp, m, s)

    beta, iK = kernel_factors(X, Y, log_hyp)
    x = rng.multivariate_normal(m, s, N_MC)
    mean = np.empty((N_MC, E))
    var = np.empty((N_MC, E))
    for lo in range(0, N_MC, 100_000):
        mean[lo : lo + 100_000], var[lo : lo + 100_000] = gp_posterior(x[lo : lo + 100_000], X, log_hyp, beta, iK)
    # Law of total (co)variance: E f = E[mean(x)], Cov f = Cov[mean(x)] + diag E[var(x)] (outputs are
    # independent given x), cov[x, f] = cov[x, mean(x)].
    Mh, seM, Sh, seS, Ch, seC = mc_moments(x, mean, extra_var=var)
    assert_within_se(Mh, seM, M, "M")
    assert_within_se(Sh, seS, S, "S")
    assert_within_se(Ch, seC, C, "C")

    # Without model uncertainty (RBF-network case) the covariance is that of the posterior mean alone,
    # and the log-noise column is ignored.
    f = mo.gp_moments_function(n, D, E, model_uncertainty=False)
    lh = log_hyp.copy()
    lh[:, -1] = 123.0
    out = f(m=m, s=s, X=X, beta=beta, log_hyp=lh)
    _, _, Sh0, seS0, _, _ = mc_moments(x, mean)
    assert_within_se(np.asarray(out["M"]).ravel(), seM, M, "M without model uncertainty")
    assert_within_se(Sh0, seS0, np.asarray(out["S"]), "S without model uncertainty")
    np.testing.assert_allclose(np.asarray(out["C"]), C, rtol=1e-12, atol=1e-14)


def reference_gp_moments(X, beta, iK, log_hyp, m, s, model_uncertainty=True):
    """The formulas of DESIGN.md section 3 written plainly with explicit loops over (i, j)."""
    n, D = X.shape
    E = beta.shape[1]
    nu = X - m
    M = np.zeros(E)
    Cv = np.zeros((D, E))
    for a in range(E):
        Lam = np.diag(np.exp(2.0 * log_hyp[a, :D]))
        q = np.array(
            [
                np.exp(2.0 * log_hyp[a, D])
                / np.sqrt(np.linalg.det(s @ np.linalg.inv(Lam) + np.eye(D)))
                * np.exp(-0.5 * v @ np.linalg.solve(s + Lam, v))
                for v in nu
            ]
        )
        M[a] = beta[:, a] @ q
        Cv[:, a] = s @ np.linalg.solve(s + Lam, nu.T @ (beta[:, a] * q))
    S = np.zeros((E, E))
    for a in range(E):
        for b in range(E):
            iLa = np.diag(np.exp(-2.0 * log_hyp[a, :D]))
            iLb = np.diag(np.exp(-2.0 * log_hyp[b, :D]))
            R = s @ (iLa + iLb) + np.eye(D)
            ka = np.exp(2.0 * log_hyp[a, D] - 0.5 * np.einsum("ij,jk,ik->i", nu, iLa, nu))
            kb = np.exp(2.0 * log_hyp[b, D] - 0.5 * np.einsum("ij,jk,ik->i", nu, iLb, nu))
            Q = np.empty((n, n))
            for i in range(n):
                for j in range(n):
                    z = iLa @ nu[i] + iLb @ nu[j]
                    Q[i, j] = ka[i] * kb[j] / np.sqrt(np.linalg.det(R)) * np.exp(0.5 * z @ np.linalg.solve(R, s @ z))
            S[a, b] = beta[:, a] @ Q @ beta[:, b] - M[a] * M[b]
            if a == b and model_uncertainty:
                S[a, a] += np.exp(2.0 * log_hyp[a, D]) - np.trace(iK[a] @ Q)
    return M, S, Cv


@pytest.mark.parametrize("model_uncertainty", [True, False])
def test_gp_moments_match_plain_formulas(model_uncertainty):
    # Same maths without the symmetric solves, log-domain exponents or matrix forms: agreement to
    # rounding (1e-10 relative to the output scale) shows those rewrites change nothing.
    rng = np.random.default_rng(7)
    n, D, E = 25, 3, 3
    X, Y, log_hyp = gp_problem(rng, n, D, E)
    beta, iK = kernel_factors(X, Y, log_hyp)
    m = rng.uniform(-0.5, 0.5, D)
    s = random_covariance(rng, D, 0.1, 1.0)
    f = mo.gp_moments_function(n, D, E, model_uncertainty=model_uncertainty)
    args = dict(m=m, s=s, X=X, beta=beta, log_hyp=log_hyp)
    if model_uncertainty:
        args["iK"] = np.concatenate(list(iK), axis=1)
    out = f(**args)
    Mr, Sr, Cr = reference_gp_moments(X, beta, iK, log_hyp, m, s, model_uncertainty)
    scale = max(1.0, np.abs(Sr).max())
    np.testing.assert_allclose(np.asarray(out["M"]).ravel(), Mr, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(np.asarray(out["S"]), Sr, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(np.asarray(out["C"]), Cr, rtol=0, atol=1e-10 * scale)
    # V = s^{-1} C, checked by multiplying back (no inverse of s).
    np.testing.assert_allclose(s @ np.asarray(out["V"]), Cr, rtol=0, atol=1e-10 * scale)
