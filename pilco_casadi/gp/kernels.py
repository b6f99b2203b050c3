"""What the full GP and the FITC model share: the SE-ARD kernel, Cholesky factors with jitter escalation, the
inverse from a factor, the check of training data, and the BLAS thread limit around their linear algebra.

Hyperparameter layout (one row per output ``a``, ``D`` inputs)::

    log_hyp[a] = [log ell_1 .. log ell_D, log alpha, log sigma_noise]      shape (E, D + 2)

with k_a(x, x') = alpha_a^2 exp(-(x - x')^T Lambda_a^{-1} (x - x') / 2), Lambda_a = diag(ell_a^2), and
observation noise variance sigma_a^2.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Iterator
from typing import TypeVar

import casadi
import numpy as np
import scipy.linalg.lapack
from numpy.typing import ArrayLike
from threadpoolctl import ThreadpoolController

from pilco_casadi._util.validation import as_matrix
from pilco_casadi.errors import CholeskyError, InvalidArgumentError

__all__ = [
    "CholeskyError",
    "se_kernel",
    "se_kernel_column",
    "cholesky_jitter",
    "inverse_from_cholesky",
    "blas_threads",
]

LOG_2PI = float(np.log(2.0 * np.pi))

_Symbolic = TypeVar("_Symbolic", casadi.SX, casadi.MX)


def se_kernel(X1: ArrayLike, X2: ArrayLike, log_ell: ArrayLike, log_alpha: float) -> np.ndarray:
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


def se_kernel_column(z: _Symbolic, X: np.ndarray, log_ell: np.ndarray, alpha2: float) -> _Symbolic:
    """The SE-ARD kernel between a symbolic input and fixed points, ``k(X, z)``, as a CasADi expression: what
    the mean ``k(X, z)^T beta`` (and the variance) of a GP at a deterministic input is built from.

    Parameters
    ----------
    z : (D, 1) casadi.SX or casadi.MX, the input
    X : (n, D) array, the training (or inducing) inputs
    log_ell : (D,) array of log length-scales
    alpha2 : float, the signal variance ``alpha^2 = exp(2 log alpha)``, computed by the caller (so that each
        caller keeps the exponential its results were made with: NumPy's and ``math.exp`` differ in the last
        bit for some arguments)

    Returns
    -------
    (n, 1) expression of ``z``'s type, ``alpha^2 exp(-|diag(1/ell) (x_i - z)|^2 / 2)``
    """
    inv_ell = np.exp(-np.asarray(log_ell, dtype=float))
    diff = casadi.DM(np.asarray(X, dtype=float) * inv_ell) - casadi.repmat((z * casadi.DM(inv_ell)).T, X.shape[0], 1)
    return float(alpha2) * casadi.exp(-0.5 * casadi.sum2(diff**2))


def cholesky_jitter(
    K: ArrayLike, name: str = "K", *, max_tries: int = 8, initial_jitter: float = 1e-10
) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of a symmetric matrix, adding diagonal jitter if needed.

    The jitter starts at ``initial_jitter * mean(diag K)`` and grows tenfold per failure, for at most
    ``max_tries`` attempts; a warning names the matrix when jitter was needed.

    Parameters
    ----------
    K : (n, n) array, symmetric
    name : str, how the matrix is called in warnings and errors
    max_tries : int, number of jittered attempts after the plain one
    initial_jitter : float, first jitter relative to the mean diagonal entry

    Returns
    -------
    L : (n, n) lower-triangular array with ``L L^T = K + jitter I``
    jitter : float, the jitter added (0.0 when none was needed)

    Raises
    ------
    CholeskyError
        Naming the matrix and its condition number when every attempt failed, or naming the matrix
        when it holds NaN or inf entries (LAPACK would otherwise return a NaN factor silently).
    """
    L, jitter = cholesky_quiet(K, name, max_tries, initial_jitter)
    if jitter > 0.0:
        warnings.warn(f"{name}: Cholesky needed jitter {jitter:.3g} on the diagonal", RuntimeWarning, stacklevel=2)
    return L, jitter


def cholesky_quiet(K: ArrayLike, name: str, max_tries: int, initial_jitter: float) -> tuple[np.ndarray, float]:
    """:func:`cholesky_jitter` without the warning, for callers that report the jitter themselves.

    Parameters and returns as :func:`cholesky_jitter` (``L`` (n, n), ``jitter``).
    """
    K = np.asarray(K, dtype=float)
    if not np.all(np.isfinite(K)):
        bad = int(K.size - np.count_nonzero(np.isfinite(K)))
        raise CholeskyError(f"{name}: cannot factorise a matrix with {bad} NaN or inf entries (size {K.shape[0]})")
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
        return L, jitter
    cond = np.linalg.cond(K)
    raise CholeskyError(
        f"{name}: Cholesky factorisation failed after {max_tries} jitter escalations up to {jitter / 10:.3g} "
        f"(condition number {cond:.3g}, size {K.shape[0]})"
    )


def inverse_from_cholesky(L: np.ndarray) -> np.ndarray:
    """Symmetric ``(L L^T)^{-1}`` from a lower Cholesky factor.

    LAPACK ``potri``: n^3 / 3 flops beyond the factor (``cho_solve`` with the identity costs three times
    as many).

    Parameters
    ----------
    L : (n, n) array, lower triangular with a positive diagonal

    Returns
    -------
    inverse : (n, n) array, symmetric (the lower triangle mirrored)

    Raises
    ------
    CholeskyError
        When LAPACK reports a zero on the diagonal of ``L``.
    """
    inv_lower, info = scipy.linalg.lapack.dpotri(L, lower=1)
    if info != 0:
        raise CholeskyError(f"inverse from the Cholesky factor failed (LAPACK potri info {info})")
    Ki = np.tril(inv_lower)
    Ki += np.tril(Ki, -1).T
    return Ki


def check_data(X: ArrayLike, Y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Training data of a GP as float arrays, checked.

    Parameters
    ----------
    X : (n, D) array, n >= 2, D >= 1, finite
    Y : (n, E) array, E >= 1, finite

    Returns
    -------
    X : (n, D) array
    Y : (n, E) array

    Raises
    ------
    InvalidArgumentError
        Naming ``X`` or ``Y`` and the expected shape.
    """
    X = as_matrix("X", X)
    n = X.shape[0]
    if n < 2:
        raise InvalidArgumentError(f"X: expected at least 2 rows (n, D), got {X.shape}")
    if X.shape[1] < 1:
        raise InvalidArgumentError(f"X: expected at least 1 column (n, D), got {X.shape}")
    Y = as_matrix("Y", Y, n)
    if Y.shape[1] < 1:
        raise InvalidArgumentError(f"Y: expected at least 1 column ({n}, E), got {Y.shape}")
    return X, Y


@functools.lru_cache(maxsize=1)
def _thread_pools() -> ThreadpoolController:
    """threadpoolctl's view of the thread pools of the libraries loaded in the process, found once.

    Finding them costs about 0.3 ms (``threadpool_limits`` does it on every call: 0.6 ms per block against
    12 us with the controller kept, measured here); NumPy's and SciPy's BLAS are loaded before this module
    runs (it imports ``scipy.linalg``), so a BLAS loaded later would be the only one missed.
    """
    return ThreadpoolController()


@contextlib.contextmanager
def blas_threads(count: int | None) -> Iterator[None]:
    """Limit the BLAS libraries to ``count`` threads inside the block, restoring them after (``None``: no change).

    Through threadpoolctl (``ThreadpoolController().limit(limits=count, user_api="blas")``, what
    ``threadpool_limits`` does), which reaches every BLAS loaded in the process, NumPy's and SciPy's
    OpenBLAS among them. The OpenBLAS of the NumPy and SciPy wheels uses one process-wide thread pool,
    so the limit holds for the whole process while the block runs, and when several Python threads use
    this at once, threadpoolctl lets only the first of them change the limit. On a shared two-core
    machine, two OpenBLAS threads per process stall each other under load: GP training at n = 200,
    D = 6, E = 4 measured 50 s with the default two threads against 0.5 s with one.

    Parameters
    ----------
    count : int >= 1 or None
    """
    if count is None:
        yield
        return
    with _thread_pools().limit(limits=int(count), user_api="blas"):
        yield
