"""SE-ARD Gaussian-process dynamics model: kernels, Cholesky factors, training, prediction.

Hyperparameter layout (one row per output ``a``, ``D`` inputs)::

    log_hyp[a] = [log ell_1 .. log ell_D, log alpha, log sigma_noise]      shape (E, D + 2)

with k_a(x, x') = alpha_a^2 exp(-(x - x')^T Lambda_a^{-1} (x - x') / 2), Lambda_a = diag(ell_a^2), and
observation noise variance sigma_a^2.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg

from ._validation import as_matrix

__all__ = [
    "CholeskyError",
    "se_kernel",
    "cholesky_jitter",
    "kernel_factors",
]


class CholeskyError(np.linalg.LinAlgError):
    """A Cholesky factorisation failed even after jitter escalation."""


def se_kernel(X1: np.ndarray, X2: np.ndarray, log_ell: np.ndarray, log_alpha: float) -> np.ndarray:
    """Squared-exponential ARD kernel matrix.

    Parameters
    ----------
    X1 : (n1, D) array
    X2 : (n2, D) array
    log_ell : (D,) array of log length-scales
    log_alpha : float, log signal standard deviation

    Returns
    -------
    K : (n1, n2) array, ``alpha^2 exp(-|diag(1/ell) (x1 - x2)|^2 / 2)``
    """
    inv_ell = np.exp(-np.asarray(log_ell, dtype=float))
    A = np.asarray(X1, dtype=float) * inv_ell
    B = np.asarray(X2, dtype=float) * inv_ell
    d2 = np.sum(A**2, 1)[:, None] + np.sum(B**2, 1)[None, :] - 2.0 * A @ B.T
    np.maximum(d2, 0.0, out=d2)
    return np.exp(2.0 * log_alpha - 0.5 * d2)


def cholesky_jitter(
    K: np.ndarray, name: str = "K", *, max_tries: int = 8, initial_jitter: float = 1e-10
) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of a symmetric matrix, adding diagonal jitter if needed.

    The jitter starts at ``initial_jitter * mean(diag K)`` and grows tenfold per failure, for at most
    ``max_tries`` attempts; a warning names the matrix when jitter was needed.

    Returns
    -------
    L : (n, n) lower-triangular array with ``L L^T = K + jitter I``
    jitter : float, the jitter added (0.0 when none was needed)

    Raises
    ------
    CholeskyError
        Naming the matrix and its condition number when every attempt failed.
    """
    K = np.asarray(K, dtype=float)
    try:
        return np.linalg.cholesky(K), 0.0
    except np.linalg.LinAlgError:
        pass
    scale = float(np.mean(np.diag(K))) if K.size else 1.0
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    jitter = initial_jitter * scale
    for _ in range(max_tries):
        try:
            L = np.linalg.cholesky(K + jitter * np.eye(K.shape[0]))
        except np.linalg.LinAlgError:
            jitter *= 10.0
            continue
        warnings.warn(f"{name}: Cholesky needed jitter {jitter:.3g} on the diagonal", RuntimeWarning, stacklevel=2)
        return L, jitter
    cond = np.linalg.cond(K) if np.all(np.isfinite(K)) else np.inf
    raise CholeskyError(
        f"{name}: Cholesky factorisation failed after {max_tries} jitter escalations up to {jitter / 10:.3g} "
        f"(condition number {cond:.3g}, size {K.shape[0]})"
    )


def kernel_factors(X, Y, log_hyp) -> tuple[np.ndarray, np.ndarray]:
    """Per-output factors of a trained GP, the data inputs of the moment-matching graphs.

    Parameters
    ----------
    X : (n, D) array, training inputs
    Y : (n, E) array, training targets
    log_hyp : (E, D + 2) array, hyperparameters (layout in the module docstring)

    Returns
    -------
    beta : (n, E) array, ``beta[:, a] = (K_a + sigma_a^2 I)^{-1} Y[:, a]``
    iK : (E, n, n) array, ``iK[a] = (K_a + sigma_a^2 I)^{-1}`` (symmetric), from Cholesky solves
    """
    X = as_matrix("X", X)
    n, D = X.shape
    Y = as_matrix("Y", Y, n)
    E = Y.shape[1]
    log_hyp = as_matrix("log_hyp", log_hyp, E, D + 2)
    beta = np.empty((n, E))
    iK = np.empty((E, n, n))
    eye = np.eye(n)
    for a in range(E):
        K = se_kernel(X, X, log_hyp[a, :D], log_hyp[a, D]) + np.exp(2.0 * log_hyp[a, D + 1]) * eye
        L, _ = cholesky_jitter(K, name=f"K + sigma^2 I of output {a}")
        beta[:, a] = scipy.linalg.cho_solve((L, True), Y[:, a])
        Ki = scipy.linalg.cho_solve((L, True), eye)
        iK[a] = 0.5 * (Ki + Ki.T)
    return beta, iK
