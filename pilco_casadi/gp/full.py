"""Full SE-ARD Gaussian-process dynamics model: training by penalised evidence maximisation, factors, prediction.

Hyperparameter layout (one row per output ``a``, ``D`` inputs; see :mod:`pilco_casadi.gp.kernels`)::

    log_hyp[a] = [log ell_1 .. log ell_D, log alpha, log sigma_noise]      shape (E, D + 2)

Training maximises the evidence of each output independently (all outputs share the inputs ``X``) with
SciPy's L-BFGS-B on the log hyperparameters. The objective of output ``a`` is

    nlml_a(theta) + sum_d ((log ell_d - log std(X_d)) / log ell_ratio_max)^p
                  + ((log alpha - log sigma) / log snr_max)^p                          (p even, e.g. 30)

whose penalty terms are flat inside ``std(X_d) / ell_ratio_max < ell_d < std(X_d) * ell_ratio_max`` and
``1 / snr_max < alpha / sigma < snr_max`` and rise steeply outside. Every evaluation does one Cholesky
factorisation, one triangular solve for ``K^{-1} y`` and one inverse from the factor (LAPACK ``potri``)
for the analytic gradient ``0.5 tr((K^{-1} - a a^T) dK/dtheta)``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import TypedDict

import casadi
import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike

from pilco_casadi._util.validation import as_matrix, is_real_number, is_whole_number
from pilco_casadi.errors import CholeskyError, InvalidArgumentError
from pilco_casadi.gp.kernels import (
    LOG_2PI,
    check_data,
    cholesky_jitter,
    cholesky_quiet,
    inverse_from_cholesky,
    se_kernel,
    se_kernel_column,
)
from pilco_casadi.gp.kernels import blas_threads as _blas_threads

__all__ = [
    "kernel_factors",
    "GPSettings",
    "TrainResult",
    "default_log_hyp",
    "negative_log_marginal_likelihood",
    "hyperparameter_penalty",
    "train_gp",
    "GPModel",
]


def _noisy_kernel(X: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free kernel ``Kf`` (n, n) and scaled inputs ``Z = X / ell`` (n, D) for one output."""
    D = X.shape[1]
    Z = X * np.exp(-theta[:D])
    sq = np.sum(Z**2, 1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (Z @ Z.T)
    np.maximum(d2, 0.0, out=d2)
    np.fill_diagonal(d2, 0.0)
    Kf = np.exp(2.0 * theta[D] - 0.5 * d2)
    return Kf, Z


def _factorise(
    X: np.ndarray, Y: np.ndarray, log_hyp: np.ndarray, max_tries: int = 8
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """Cholesky factors (E of (n, n)), beta (n, E), inverses (E, n, n) of ``K_a + sigma_a^2 I`` and the
    negative log marginal likelihood (E,) from the same factors."""
    n, D = X.shape
    E = Y.shape[1]
    chols: list[np.ndarray] = []
    beta = np.empty((n, E))
    iK = np.empty((E, n, n))
    nlml = np.empty(E)
    for a in range(E):
        Kf, _ = _noisy_kernel(X, log_hyp[a])
        Kf[np.diag_indices(n)] += np.exp(2.0 * log_hyp[a, D + 1])
        L, _ = cholesky_jitter(Kf, name=f"K + sigma^2 I of output {a}", max_tries=max_tries)
        chols.append(L)
        beta[:, a] = scipy.linalg.cho_solve((L, True), Y[:, a], check_finite=False)
        iK[a] = inverse_from_cholesky(L)
        nlml[a] = 0.5 * float(Y[:, a] @ beta[:, a]) + float(np.sum(np.log(np.diag(L)))) + 0.5 * n * LOG_2PI
    return chols, beta, iK, nlml


def kernel_factors(X: ArrayLike, Y: ArrayLike, log_hyp: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Per-output factors of a trained GP, the data inputs of the moment-matching graphs.

    Parameters
    ----------
    X : (n, D) array, training inputs
    Y : (n, E) array, training targets
    log_hyp : (E, D + 2) array, hyperparameters (layout in the module docstring)

    Returns
    -------
    beta : (n, E) array, ``beta[:, a] = (K_a + sigma_a^2 I)^{-1} Y[:, a]``
    iK : (E, n, n) array, ``iK[a] = (K_a + sigma_a^2 I)^{-1}`` (symmetric), from the Cholesky factor

    The factorisation runs with one BLAS thread (:func:`pilco_casadi.gp.kernels.blas_threads`).
    """
    X = as_matrix("X", X)
    n, D = X.shape
    Y = as_matrix("Y", Y, n)
    E = Y.shape[1]
    log_hyp = as_matrix("log_hyp", log_hyp, E, D + 2)
    with _blas_threads(1):
        _, beta, iK, _ = _factorise(X, Y, log_hyp)
    return beta, iK


# --------------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------------


@dataclass
class GPSettings:
    """Settings of GP hyperparameter training, validated once on construction.

    Attributes
    ----------
    max_iter : int
        Iteration cap of L-BFGS-B per output (each output is an independent problem).
    snr_max : float
        Signal-to-noise ratio ``alpha / sigma`` above which the penalty rises steeply.
    ell_ratio_max : float
        Length-scales are kept within ``[std(X_d) / ell_ratio_max, std(X_d) * ell_ratio_max]``.
    penalty_power : int
        Even power ``p`` of the penalty terms (30 gives a nearly flat floor with steep walls).
    initial_noise_ratio : float
        Default initial noise is ``std(Y_a) / initial_noise_ratio``.
    gtol : float
        L-BFGS-B projected-gradient tolerance.
    ftol : float
        L-BFGS-B relative objective-decrease tolerance.
    max_jitter_tries : int
        Jitter escalations allowed per Cholesky factorisation (see :func:`cholesky_jitter`).
    blas_threads : int or None
        BLAS threads while training, factorising and predicting, restored afterwards; ``None`` leaves
        the process setting alone (:func:`pilco_casadi.gp.kernels.blas_threads`: with the OpenBLAS of the
        NumPy and SciPy wheels the limit holds for the whole process meanwhile). One thread is the default
        because two threads per process stall under load on a shared two-core machine.
    """

    max_iter: int = 300
    snr_max: float = 1000.0
    ell_ratio_max: float = 100.0
    penalty_power: int = 30
    initial_noise_ratio: float = 10.0
    gtol: float = 1e-5
    ftol: float = 2.2e-9
    max_jitter_tries: int = 8
    blas_threads: int | None = 1

    def __post_init__(self) -> None:
        if not is_whole_number(self.max_iter) or self.max_iter < 0:
            raise InvalidArgumentError(f"max_iter: expected a non-negative integer, got {self.max_iter!r}")
        if not is_real_number(self.snr_max) or self.snr_max <= 1.0:
            raise InvalidArgumentError(f"snr_max: expected a finite number > 1, got {self.snr_max!r}")
        if not is_real_number(self.ell_ratio_max) or self.ell_ratio_max <= 1.0:
            raise InvalidArgumentError(f"ell_ratio_max: expected a finite number > 1, got {self.ell_ratio_max!r}")
        if not is_whole_number(self.penalty_power) or self.penalty_power < 2 or self.penalty_power % 2:
            raise InvalidArgumentError(f"penalty_power: expected an even integer >= 2, got {self.penalty_power!r}")
        if not is_real_number(self.initial_noise_ratio) or self.initial_noise_ratio <= 0.0:
            raise InvalidArgumentError(
                f"initial_noise_ratio: expected a finite number > 0, got {self.initial_noise_ratio!r}"
            )
        for name in ("gtol", "ftol"):
            v = getattr(self, name)
            if not is_real_number(v) or v <= 0.0:
                raise InvalidArgumentError(f"{name}: expected a finite number > 0, got {v!r}")
        if not is_whole_number(self.max_jitter_tries) or self.max_jitter_tries < 0:
            raise InvalidArgumentError(
                f"max_jitter_tries: expected a non-negative integer, got {self.max_jitter_tries!r}"
            )
        if self.blas_threads is not None and (not is_whole_number(self.blas_threads) or self.blas_threads < 1):
            raise InvalidArgumentError(f"blas_threads: expected None or a positive integer, got {self.blas_threads!r}")
        self.max_iter = int(self.max_iter)
        self.penalty_power = int(self.penalty_power)
        self.max_jitter_tries = int(self.max_jitter_tries)


@dataclass
class TrainResult:
    """Outcome of :func:`train_gp`, one entry per output ``a``.

    Attributes
    ----------
    log_hyp : (E, D + 2) array
        Optimised log hyperparameters (the best finite point found).
    nlml : (E,) array
        Negative log marginal likelihood at ``log_hyp`` (without the penalty).
    objective : (E,) array
        Penalised objective at ``log_hyp`` (the minimised quantity).
    iterations : (E,) int array
        L-BFGS-B iterations taken.
    evaluations : (E,) int array
        Objective-and-gradient evaluations taken.
    converged : (E,) bool array
        ``False`` where the optimiser stopped without meeting its tolerances (iteration cap,
        line-search failure, or a non-finite evaluation).
    messages : list of str
        The optimiser's message per output.
    wall_time : float
        Seconds spent in training.
    """

    log_hyp: np.ndarray
    nlml: np.ndarray
    objective: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    converged: np.ndarray
    messages: list[str] = field(default_factory=list)
    wall_time: float = 0.0


def _input_spread(X: np.ndarray, what: str) -> np.ndarray:
    """Per-column sample standard deviation (ddof 1) of (n, k) data; constant columns count as 1."""
    std = np.std(X, axis=0, ddof=1)
    const = ~(std > 0.0)
    if np.any(const):
        warnings.warn(
            f"{what}: column(s) {np.flatnonzero(const).tolist()} are constant; their spread is taken as 1",
            RuntimeWarning,
            stacklevel=3,
        )
        std = np.where(const, 1.0, std)
    return std


def default_log_hyp(X: ArrayLike, Y: ArrayLike, settings: GPSettings | None = None) -> np.ndarray:
    """Initial log hyperparameters from the data spread.

    ``log ell_d = log std(X_d)``, ``log alpha_a = log std(Y_a)``,
    ``log sigma_a = log(std(Y_a) / settings.initial_noise_ratio)`` (sample standard deviations).

    Parameters
    ----------
    X : (n, D) array, training inputs
    Y : (n, E) array, training targets
    settings : GPSettings, optional

    Returns
    -------
    log_hyp : (E, D + 2) array
    """
    settings = GPSettings() if settings is None else settings
    X, Y = check_data(X, Y)
    sx = _input_spread(X, "X")
    sy = _input_spread(Y, "Y")
    E = Y.shape[1]
    log_hyp = np.empty((E, X.shape[1] + 2))
    log_hyp[:, :-2] = np.log(sx)[None, :]
    log_hyp[:, -2] = np.log(sy)
    log_hyp[:, -1] = np.log(sy / settings.initial_noise_ratio)
    return log_hyp


def _nlml_single(
    X: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    *,
    gradient: bool,
    max_tries: int,
    name: str,
    jitter_log: list[str] | None = None,
) -> tuple[float, np.ndarray | None]:
    """Negative log marginal likelihood of one output and its gradient w.r.t. ``theta`` (D + 2,).

    Jitter is reported by a warning, or appended to ``jitter_log`` when one is given."""
    n, D = X.shape
    Kf, Z = _noisy_kernel(X, theta)
    s2 = float(np.exp(2.0 * theta[D + 1]))
    K = Kf.copy()
    K[np.diag_indices(n)] += s2
    if jitter_log is None:
        L, _ = cholesky_jitter(K, name=name, max_tries=max_tries)
    else:
        L, jitter = cholesky_quiet(K, name, max_tries, 1e-10)
        if jitter > 0.0:
            jitter_log.append(f"{name}: Cholesky needed jitter {jitter:.3g} on the diagonal")
    del K
    a = scipy.linalg.cho_solve((L, True), y, check_finite=False)
    f = 0.5 * float(y @ a) + float(np.sum(np.log(np.diag(L)))) + 0.5 * n * LOG_2PI
    if not gradient:
        return f, None
    W = inverse_from_cholesky(L)
    del L
    trace_W = float(np.trace(W)) - float(a @ a)
    W -= np.outer(a, a)  # W = K^{-1} - a a^T
    W *= Kf  # W .* Kf, the common factor of every kernel-parameter gradient
    g = np.empty(D + 2)
    g[D] = float(np.sum(W))  # dK/dlog alpha = 2 Kf
    g[D + 1] = s2 * trace_W  # dK/dlog sigma = 2 sigma^2 I
    # dK/dlog ell_d = Kf .* D2_d with D2_d[i, j] = (z_id - z_jd)^2; the diagonal of D2_d is zero, so
    # dropping the diagonal of W .* Kf first removes cancelling terms from the expansion below.
    np.fill_diagonal(W, 0.0)
    r = np.sum(W, axis=1)
    P = W @ Z
    # sum_ij M_ij (z_id - z_jd)^2 = 2 sum_i z_id^2 r_i - 2 sum_i z_id (M Z)_id for symmetric M
    g[:D] = np.sum(Z**2 * r[:, None], axis=0) - np.sum(Z * P, axis=0)
    return f, g


def negative_log_marginal_likelihood(
    X: ArrayLike, Y: ArrayLike, log_hyp: ArrayLike, *, max_jitter_tries: int = 8, blas_threads: int | None = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Negative log marginal likelihood of each output and its analytic gradient.

    ``nlml_a = y_a^T (K_a + sigma_a^2 I)^{-1} y_a / 2 + log|K_a + sigma_a^2 I| / 2 + n log(2 pi) / 2``.

    Parameters
    ----------
    X : (n, D) array, training inputs
    Y : (n, E) array, training targets
    log_hyp : (E, D + 2) array, log hyperparameters (layout in the module docstring)
    max_jitter_tries : int, jitter escalations allowed per Cholesky factorisation
    blas_threads : int or None, BLAS threads meanwhile (see :class:`GPSettings`)

    Returns
    -------
    nlml : (E,) array
    grad : (E, D + 2) array, ``d nlml_a / d log_hyp[a]``
    """
    X, Y = check_data(X, Y)
    E, D = Y.shape[1], X.shape[1]
    log_hyp = as_matrix("log_hyp", log_hyp, E, D + 2)
    Xc = X - np.mean(X, axis=0)  # the kernel depends on differences only; centring helps the gradient
    nlml = np.empty(E)
    grad = np.empty((E, D + 2))
    with _blas_threads(blas_threads):
        for a in range(E):
            f, g = _nlml_single(
                Xc, Y[:, a], log_hyp[a], gradient=True, max_tries=max_jitter_tries, name=f"K + sigma^2 I of output {a}"
            )
            nlml[a] = f
            grad[a] = g
    return nlml, grad


def _penalty_single(theta: np.ndarray, log_std_x: np.ndarray, settings: GPSettings) -> tuple[float, np.ndarray]:
    D = log_std_x.size
    p = settings.penalty_power
    g = np.zeros(D + 2)
    c_ell = 1.0 / np.log(settings.ell_ratio_max)
    u = (theta[:D] - log_std_x) * c_ell
    pen = float(np.sum(u**p))
    g[:D] = p * u ** (p - 1) * c_ell
    c_snr = 1.0 / np.log(settings.snr_max)
    v = (theta[D] - theta[D + 1]) * c_snr
    pen += float(v**p)
    g[D] = p * v ** (p - 1) * c_snr
    g[D + 1] = -g[D]
    return pen, g


def hyperparameter_penalty(
    log_hyp: ArrayLike, X: ArrayLike, settings: GPSettings | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Penalty on extreme length-scales and signal-to-noise ratios, and its gradient.

    ``pen_a = sum_d ((log ell_ad - log std(X_d)) / log ell_ratio_max)^p
    + ((log alpha_a - log sigma_a) / log snr_max)^p`` with ``p = settings.penalty_power``.

    Parameters
    ----------
    log_hyp : (E, D + 2) array, log hyperparameters
    X : (n, D) array, training inputs (only their per-column sample standard deviation enters)
    settings : GPSettings, optional

    Returns
    -------
    penalty : (E,) array
    grad : (E, D + 2) array, ``d penalty_a / d log_hyp[a]``
    """
    settings = GPSettings() if settings is None else settings
    X = as_matrix("X", X)
    if X.shape[0] < 2:
        raise InvalidArgumentError(f"X: expected at least 2 rows (n, D), got {X.shape}")
    D = X.shape[1]
    log_hyp = as_matrix("log_hyp", log_hyp, None, D + 2)
    log_std_x = np.log(_input_spread(X, "X"))
    pen = np.empty(log_hyp.shape[0])
    grad = np.empty_like(log_hyp)
    for a in range(log_hyp.shape[0]):
        pen[a], grad[a] = _penalty_single(log_hyp[a], log_std_x, settings)
    return pen, grad


def _into_penalty_range(log_hyp0: np.ndarray, log_std_x: np.ndarray, settings: GPSettings) -> np.ndarray:
    """Move a starting point that lies far outside the penalised range onto the range boundary.

    With ``u`` a penalty term's base (e.g. ``(log alpha - log sigma) / log snr_max``), a term with
    ``|u| > 1.5`` (penalty above 1e5 for p = 30) is reset to ``|u| = 1``. No optimum lies there: for
    the SNR a stationary point has ``u <= (n log snr_max / p)^(1 / (p - 1))`` = 1.31 even for n = 1e4
    (the evidence gradient in log sigma is at most n); for a length-scale ``|u| = 1.5`` would need an
    evidence gradient of ``p 1.5^(p-1) / log ell_ratio_max`` ~ 8e5 to balance the penalty. Far outside,
    the penalty dominates the first line search and can leave the optimiser in a poor region, and a
    noise below the rounding level of K makes the likelihood need jitter and lose its dependence on sigma.
    """
    D = log_std_x.size
    theta = log_hyp0.copy()
    r = np.log(settings.ell_ratio_max)
    u = (theta[:, :D] - log_std_x) / r
    far = np.abs(u) > 1.5
    theta[:, :D] = np.where(far, log_std_x + np.sign(u) * r, theta[:, :D])
    q = np.log(settings.snr_max)
    v = (theta[:, D] - theta[:, D + 1]) / q
    far_snr = np.abs(v) > 1.5
    theta[:, D + 1] = np.where(far_snr, theta[:, D] - np.sign(v) * q, theta[:, D + 1])
    moved = np.flatnonzero(np.any(far, axis=1) | far_snr)
    if moved.size:
        warnings.warn(
            f"log_hyp0: output(s) {moved.tolist()} start far outside the penalised range; moved onto its boundary",
            RuntimeWarning,
            stacklevel=3,
        )
    return theta


class _StopTraining(Exception):
    """Raised inside the objective when an evaluation is not finite."""


class _Best(TypedDict):
    """The best finite point of one output's training: objective ``f``, log hyperparameters ``x`` (D + 2,)
    and the likelihood part ``nlml`` of ``f``."""

    f: float
    x: np.ndarray
    nlml: float


def _train_single(
    Xc: np.ndarray, y: np.ndarray, theta0: np.ndarray, log_std_x: np.ndarray, settings: GPSettings, a: int
) -> tuple[np.ndarray, float, float, int, int, bool, str]:
    name = f"K + sigma^2 I of output {a}"
    best: _Best = {"f": np.inf, "x": theta0.copy(), "nlml": np.nan}
    counts = {"nit": 0, "nfev": 0}
    jitter_msgs: list[str] = []
    failure = {"cholesky": False}

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        counts["nfev"] += 1
        try:
            # overflow and NaN are detected below from the values themselves
            with np.errstate(over="ignore", invalid="ignore"):
                f, g = _nlml_single(
                    Xc, y, theta, gradient=True, max_tries=settings.max_jitter_tries, name=name, jitter_log=jitter_msgs
                )
                pen, gpen = _penalty_single(theta, log_std_x, settings)
        except CholeskyError as exc:
            failure["cholesky"] = True
            raise _StopTraining(str(exc)) from exc
        total = f + pen
        gtot = g + gpen
        if not (np.isfinite(total) and np.all(np.isfinite(gtot))):
            raise _StopTraining(f"non-finite objective or gradient at log_hyp {np.array2string(theta, precision=3)}")
        if total < best["f"]:
            best.update({"f": total, "x": theta.copy(), "nlml": f})
        return total, gtot

    def callback(_xk: np.ndarray) -> None:
        counts["nit"] += 1

    converged = False
    try:
        res = scipy.optimize.minimize(
            objective,
            theta0,
            jac=True,
            method="L-BFGS-B",
            callback=callback,
            options={
                "maxiter": settings.max_iter,
                "maxfun": max(3 * settings.max_iter, 20),
                "gtol": settings.gtol,
                "ftol": settings.ftol,
            },
        )
        converged = bool(res.success)
        message = str(res.message)
        nit = int(res.nit)
        if not converged:
            warnings.warn(
                f"output {a}: L-BFGS-B did not converge in {nit} iterations ({message})", RuntimeWarning, stacklevel=3
            )
    except _StopTraining as exc:
        message = f"stopped: {exc}"
        nit = counts["nit"]
        warnings.warn(
            f"output {a}: {message}; keeping the best hyperparameters found so far", RuntimeWarning, stacklevel=3
        )
    if jitter_msgs:
        warnings.warn(
            f"output {a}: {len(jitter_msgs)} of {counts['nfev']} likelihood evaluations needed Cholesky jitter "
            f"(last: {jitter_msgs[-1]})",
            RuntimeWarning,
            stacklevel=3,
        )
    if not np.isfinite(best["f"]):
        text = f"log_hyp0: the objective of output {a} is not finite at the starting point ({message})"
        if failure["cholesky"]:
            raise CholeskyError(text)
        raise InvalidArgumentError(text)
    return (
        np.asarray(best["x"]),
        float(best["nlml"]),
        float(best["f"]),
        nit,
        counts["nfev"],
        converged,
        message,
    )


def train_gp(
    X: ArrayLike, Y: ArrayLike, log_hyp0: ArrayLike | None = None, settings: GPSettings | None = None
) -> TrainResult:
    """Train one SE-ARD GP per output by penalised evidence maximisation.

    Each output is an independent L-BFGS-B problem on its ``D + 2`` log hyperparameters with the
    analytic gradient; the penalty is described in the module docstring. When an evaluation fails
    (non-finite value or gradient, or a Cholesky failure after jitter escalation) the output keeps the
    best hyperparameters evaluated so far, is flagged as not converged, and a ``RuntimeWarning`` says so.

    Parameters
    ----------
    X : (n, D) array, training inputs, n >= 2
    Y : (n, E) array, training targets
    log_hyp0 : (E, D + 2) array, optional
        Starting point (e.g. the previous hyperparameters); by default :func:`default_log_hyp`. Terms
        far outside the penalised range (penalty above 1e5) are moved onto its boundary, with a warning.
    settings : GPSettings, optional

    Returns
    -------
    TrainResult
        ``log_hyp`` (E, D + 2), ``nlml`` (E,), ``objective`` (E,), ``iterations`` (E,),
        ``evaluations`` (E,), ``converged`` (E,), ``messages``, ``wall_time``.
    """
    t0 = time.perf_counter()
    settings = GPSettings() if settings is None else settings
    if not isinstance(settings, GPSettings):
        raise InvalidArgumentError(f"settings: expected a GPSettings, got {type(settings).__name__}")
    X, Y = check_data(X, Y)
    n, D = X.shape
    E = Y.shape[1]
    log_std_x = np.log(_input_spread(X, "X"))
    if log_hyp0 is None:
        theta0 = default_log_hyp(X, Y, settings)
    else:
        theta0 = _into_penalty_range(as_matrix("log_hyp0", log_hyp0, E, D + 2), log_std_x, settings)
    Xc = X - np.mean(X, axis=0)
    out = np.empty((E, D + 2))
    nlml = np.empty(E)
    obj = np.empty(E)
    nit = np.zeros(E, dtype=int)
    nfev = np.zeros(E, dtype=int)
    conv = np.zeros(E, dtype=bool)
    messages: list[str] = []
    with _blas_threads(settings.blas_threads):
        for a in range(E):
            x, f, fo, k, m, c, msg = _train_single(Xc, Y[:, a], theta0[a], log_std_x, settings, a)
            out[a], nlml[a], obj[a], nit[a], nfev[a], conv[a] = x, f, fo, k, m, c
            messages.append(msg)
    return TrainResult(
        log_hyp=out,
        nlml=nlml,
        objective=obj,
        iterations=nit,
        evaluations=nfev,
        converged=conv,
        messages=messages,
        wall_time=time.perf_counter() - t0,
    )


# --------------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------------


class GPModel:
    """SE-ARD GP dynamics model, one independent GP per output sharing the inputs.

    Parameters
    ----------
    settings : GPSettings, optional
        Training settings.

    Attributes
    ----------
    X_ : (n, D) array, training inputs
    Y_ : (n, E) array, training targets
    log_hyp_ : (E, D + 2) array, trained log hyperparameters
    beta_ : (n, E) array, ``(K_a + sigma_a^2 I)^{-1} Y[:, a]`` per column
    iK_ : (E, n, n) array, ``(K_a + sigma_a^2 I)^{-1}``
    nlml_ : (E,) array, negative log marginal likelihood (without the penalty)
    result_ : TrainResult, the full training record
    """

    def __init__(self, settings: GPSettings | None = None) -> None:
        self.settings = GPSettings() if settings is None else settings
        if not isinstance(self.settings, GPSettings):
            raise InvalidArgumentError(f"settings: expected a GPSettings, got {type(self.settings).__name__}")

    def fit(self, X: ArrayLike, Y: ArrayLike, log_hyp0: ArrayLike | None = None) -> GPModel:
        """Train the hyperparameters and factorise the kernel matrices.

        Parameters
        ----------
        X : (n, D) array, training inputs, n >= 2
        Y : (n, E) array, training targets
        log_hyp0 : (E, D + 2) array, optional, warm start (e.g. the previous ``log_hyp_``)

        Returns
        -------
        self
        """
        X, Y = check_data(X, Y)
        result = train_gp(X, Y, log_hyp0, self.settings)
        return self._set(X, Y, result.log_hyp, result)

    def set_hyperparameters(self, X: ArrayLike, Y: ArrayLike, log_hyp: ArrayLike) -> GPModel:
        """Use given hyperparameters without training (e.g. to condition on new data).

        Parameters
        ----------
        X : (n, D) array, inputs
        Y : (n, E) array, targets
        log_hyp : (E, D + 2) array, log hyperparameters

        Returns
        -------
        self
        """
        X, Y = check_data(X, Y)
        log_hyp = as_matrix("log_hyp", log_hyp, Y.shape[1], X.shape[1] + 2)
        return self._set(X, Y, log_hyp.copy(), None)

    def _set(self, X: np.ndarray, Y: np.ndarray, log_hyp: np.ndarray, result: TrainResult | None) -> GPModel:
        with _blas_threads(self.settings.blas_threads):
            chols, beta, iK, nlml = _factorise(X, Y, log_hyp, self.settings.max_jitter_tries)
        self.X_ = X.copy()
        self.Y_ = Y.copy()
        self.log_hyp_ = log_hyp
        self.beta_ = beta
        self.iK_ = iK
        self._chol = chols
        self.nlml_ = nlml
        self.result_ = result
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "log_hyp_"):
            raise RuntimeError("GPModel: call fit(X, Y) before predicting")

    @property
    def n_inputs(self) -> int:
        """Input dimension D of the fitted model."""
        self._check_fitted()
        return self.X_.shape[1]

    @property
    def n_outputs(self) -> int:
        """Output dimension E of the fitted model."""
        self._check_fitted()
        return self.Y_.shape[1]

    def predict(self, Xs: ArrayLike, *, include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance at deterministic test inputs.

        Parameters
        ----------
        Xs : (m, D) array, test inputs
        include_noise : bool
            Add the observation noise ``sigma_a^2`` to the latent variance.

        Returns
        -------
        mean : (m, E) array
        var : (m, E) array, latent-function variance ``alpha_a^2 - k_*^T (K_a + sigma_a^2 I)^{-1} k_*``
            (clipped at 0), plus ``sigma_a^2`` when ``include_noise``
        """
        self._check_fitted()
        D = self.X_.shape[1]
        E = self.Y_.shape[1]
        Xs = as_matrix("Xs", Xs, None, D)
        m = Xs.shape[0]
        mean = np.empty((m, E))
        var = np.empty((m, E))
        with _blas_threads(self.settings.blas_threads):
            self._predict_into(Xs, include_noise, mean, var)
        return mean, var

    def _predict_into(self, Xs: np.ndarray, include_noise: bool, mean: np.ndarray, var: np.ndarray) -> None:
        D = self.X_.shape[1]
        for a in range(self.Y_.shape[1]):
            theta = self.log_hyp_[a]
            Ks = se_kernel(self.X_, Xs, theta[:D], theta[D])  # (n, m)
            mean[:, a] = Ks.T @ self.beta_[:, a]
            V = scipy.linalg.solve_triangular(self._chol[a], Ks, lower=True, check_finite=False)
            v = np.exp(2.0 * theta[D]) - np.sum(V**2, axis=0)
            np.maximum(v, 0.0, out=v)
            if include_noise:
                v += np.exp(2.0 * theta[D + 1])
            var[:, a] = v

    def moment_inputs(self) -> dict[str, np.ndarray]:
        """Data inputs of the moment-matching graph ``moments.gp_moments_function(n, D, E)``.

        Returns
        -------
        dict with
            ``"X"`` : (n, D) array, training inputs;
            ``"beta"`` : (n, E) array;
            ``"log_hyp"`` : (E, D + 2) array;
            ``"iK"`` : (n, n * E) array, columns ``a * n:(a + 1) * n`` hold ``(K_a + sigma_a^2 I)^{-1}``.
        """
        self._check_fitted()
        n = self.X_.shape[0]
        E = self.Y_.shape[1]
        iK_side = np.ascontiguousarray(self.iK_.transpose(1, 0, 2).reshape(n, E * n))
        return {"X": self.X_.copy(), "beta": self.beta_.copy(), "log_hyp": self.log_hyp_.copy(), "iK": iK_side}

    def to_function(self, name: str = "gp_predict", *, include_noise: bool = False) -> casadi.Function:
        """Deterministic-input prediction as a CasADi Function with the training data embedded.

        Parameters
        ----------
        name : str, name of the Function
        include_noise : bool, add ``sigma_a^2`` to the variance output

        Returns
        -------
        casadi.Function
            ``name(x: (D, 1)) -> (mean: (E, 1), var: (E, 1))``, the same quantities as :meth:`predict`
            for one input (the variance from the stored inverse ``iK_``, clipped at 0).
        """
        self._check_fitted()
        D = self.X_.shape[1]
        E = self.Y_.shape[1]
        x = casadi.MX.sym("x", D, 1)
        means = []
        variances = []
        for a in range(E):
            theta = self.log_hyp_[a]
            alpha2 = float(np.exp(2.0 * theta[D]))
            k = se_kernel_column(x, self.X_, theta[:D], alpha2)
            means.append(casadi.dot(casadi.DM(self.beta_[:, a]), k))
            v = casadi.fmax(alpha2 - casadi.bilin(casadi.DM(self.iK_[a]), k, k), 0.0)
            if include_noise:
                v = v + float(np.exp(2.0 * theta[D + 1]))
            variances.append(v)
        return casadi.Function(name, [x], [casadi.vertcat(*means), casadi.vertcat(*variances)], ["x"], ["mean", "var"])
