"""Compiled value-and-gradient Functions and padded GP data, so policy searches reuse built graphs.

Two independent tools:

Code generation cache
    :func:`compiled_function` writes the C code of a ``casadi.Function`` (``casadi.CodeGenerator``),
    compiles it with the system C compiler into a shared library and loads it with
    ``casadi.external``. Libraries are cached on disk under a SHA-256 hash of the generated source,
    the compiler command and the compiler's version; the source names the CasADi version and every
    shape, so a new trial with the same structure loads the library in milliseconds instead of
    compiling again, and any change of structure, code or compiler gives a new file. A library is
    written to a temporary name and renamed into place, so concurrent processes never load a partial
    file. :class:`CompileSettings` holds the switch (``enabled``; also the environment variable
    ``PILCO_CASADI_NO_COMPILE=1``), the cache folder and the flags.

Padding to size buckets
    The horizon graph is fixed by ``n``, the number of GP points, which grows by T points per trial.
    :func:`padded_size` rounds n up to a bucket and :func:`pad_gp_data` appends points with zero
    ``beta`` and zero rows and columns of ``iK``. Every GP moment is a sum over points of terms each
    multiplied by a ``beta`` entry or an ``iK`` entry, so the padded points add exact zeros: mean,
    covariances, value and gradient are those of the unpadded data (up to the order of floating-point
    summation, which only appends zero terms). The padded inputs repeat the first training input, so
    every kernel value stays finite.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_matrix

__all__ = [
    "CompileSettings",
    "cache_key",
    "compiled_function",
    "compiled_value_function",
    "padded_size",
    "pad_gp_data",
]


def _default_cache_dir() -> Path:
    env = os.environ.get("PILCO_CASADI_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pilco_casadi"


@dataclass(frozen=True)
class CompileSettings:
    """How :func:`compiled_function` builds and caches shared libraries.

    Attributes
    ----------
    enabled : bool
        Compile at all; when false (or when the environment variable ``PILCO_CASADI_NO_COMPILE`` is
        ``1``) the Function is returned unchanged and runs on CasADi's virtual machine.
    cache_dir : pathlib.Path
        Folder of the cached libraries (default ``$PILCO_CASADI_CACHE`` or ``~/.cache/pilco_casadi``).
    compiler : str
        C compiler executable.
    flags : tuple of str
        Optimisation flags (``-fPIC -shared`` are always added). ``-O2`` by default: measured on the
        cart-pole value function, ``-O3 -march=native`` gained about 12 % at n = 40 for a slower
        compile and a machine-specific library.
    """

    enabled: bool = True
    cache_dir: Path = field(default_factory=_default_cache_dir)
    compiler: str = "gcc"
    flags: tuple[str, ...] = ("-O2",)

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"enabled: expected a bool, got {self.enabled!r}")
        object.__setattr__(self, "cache_dir", Path(self.cache_dir))
        if not isinstance(self.compiler, str) or not self.compiler:
            raise ValueError(f"compiler: expected a non-empty command name, got {self.compiler!r}")
        if isinstance(self.flags, str) or not all(isinstance(f, str) for f in self.flags):
            raise ValueError(f"flags: expected a tuple of strings, got {self.flags!r}")
        object.__setattr__(self, "flags", tuple(self.flags))

    @property
    def active(self) -> bool:
        """True when compilation is enabled and not switched off by ``PILCO_CASADI_NO_COMPILE=1``."""
        return self.enabled and os.environ.get("PILCO_CASADI_NO_COMPILE", "") not in ("1", "true", "yes")


def _compiler_version(compiler: str) -> str:
    try:
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        raise RuntimeError(f"compiler: cannot run {compiler!r} ({exc})") from exc
    return out.stdout.splitlines()[0] if out.stdout else ""


def _generate_source(fn: ca.Function, folder: Path) -> Path:
    base = f"{fn.name()}_src"
    cg = ca.CodeGenerator(f"{base}.c", {"with_header": False})
    cg.add(fn)
    return Path(cg.generate(str(folder) + os.sep))


def cache_key(source: str, settings: CompileSettings) -> str:
    """SHA-256 hex digest identifying a library: generated source, compiler, its version and the flags.

    Parameters
    ----------
    source : str, the generated C code (it names the CasADi version and every shape)
    settings : CompileSettings

    Returns
    -------
    str, 64 hexadecimal characters
    """
    h = hashlib.sha256()
    for part in (source, settings.compiler, _compiler_version(settings.compiler), " ".join(settings.flags)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def compiled_function(fn: ca.Function, settings: CompileSettings | None = None) -> ca.Function:
    """The same Function compiled to native code, from the disk cache when it is there.

    Parameters
    ----------
    fn : casadi.Function, any Function CasADi can generate C code for
    settings : CompileSettings, optional

    Returns
    -------
    casadi.Function
        ``casadi.external(fn.name(), library)`` with the inputs, outputs and their names of ``fn``;
        ``fn`` itself when compilation is switched off. If the compiler fails, a ``RuntimeWarning`` gives
        its message and ``fn`` is returned, so a missing compiler slows a run down but never stops it.
    """
    settings = CompileSettings() if settings is None else settings
    if not isinstance(settings, CompileSettings):
        raise ValueError(f"settings: expected a CompileSettings, got {type(settings).__name__}")
    if not isinstance(fn, ca.Function):
        raise ValueError(f"fn: expected a casadi.Function, got {type(fn).__name__}")
    if not settings.active:
        return fn
    settings.cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=settings.cache_dir, prefix=".build_") as tmp:
        src = _generate_source(fn, Path(tmp))
        try:
            key = cache_key(src.read_text(), settings)
        except RuntimeError as exc:
            warnings.warn(f"{exc}; using the uncompiled Function", RuntimeWarning, stacklevel=2)
            return fn
        lib = settings.cache_dir / f"{fn.name()}_{key[:24]}.so"
        if not lib.exists():
            part = Path(tmp) / lib.name
            cmd = [settings.compiler, *settings.flags, "-fPIC", "-shared", str(src), "-o", str(part), "-lm"]
            run = subprocess.run(cmd, capture_output=True, text=True)
            if run.returncode != 0:
                warnings.warn(
                    f"compiling {fn.name()} failed ({' '.join(cmd)}): {run.stderr.strip()[:2000]}; "
                    "using the uncompiled Function",
                    RuntimeWarning,
                    stacklevel=2,
                )
                return fn
            shutil.move(str(part), str(lib.with_suffix(".so.part")))
            os.replace(lib.with_suffix(".so.part"), lib)
    return ca.external(fn.name(), str(lib))


def compiled_value_function(structure, settings: CompileSettings | None = None) -> ca.Function:
    """:func:`pilco_casadi.rollout.value_function` of ``structure``, compiled and cached on disk.

    Parameters
    ----------
    structure : pilco_casadi.rollout.Structure
    settings : CompileSettings, optional

    Returns
    -------
    casadi.Function with the inputs and outputs of ``value_function(structure)`` (``J`` (1, 1), ``dJ``
    (n_theta, 1)).
    """
    from .rollout import value_function

    return compiled_function(value_function(structure), settings)


def padded_size(n: int, *, ratio: float = 1.25, multiple: int = 8) -> int:
    """The bucket a GP of ``n`` points is padded to: the smallest ``multiple * ceil(ratio^k)`` >= n.

    Buckets grow geometrically, so a run whose data grow by T points per trial builds O(log n) graphs
    instead of one per trial, and padding costs at most a factor ``ratio`` in n (``ratio^2`` in the
    O(n^2) moment matching) -- about 1.56 in the worst case, 1.25 on average, for the defaults.

    Parameters
    ----------
    n : int >= 1
    ratio : float > 1, growth of consecutive buckets
    multiple : int >= 1, every bucket is a multiple of it

    Returns
    -------
    int, the bucket size (>= n)
    """
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    if not (isinstance(ratio, (int, float)) and math.isfinite(ratio) and ratio > 1.0):
        raise ValueError(f"ratio: expected a finite number > 1, got {ratio!r}")
    if isinstance(multiple, bool) or int(multiple) != multiple or multiple < 1:
        raise ValueError(f"multiple: expected a positive integer, got {multiple!r}")
    size = float(multiple)
    while True:
        bucket = int(multiple * math.ceil(size / multiple))
        if bucket >= n:
            return bucket
        size *= ratio


def pad_gp_data(data: dict[str, ArrayLike], n_pad: int) -> dict[str, np.ndarray]:
    """Pad the moment-matching inputs of a GP with points that contribute exact zeros.

    Parameters
    ----------
    data : dict with ``"X"`` (n, D), ``"beta"`` (n, E), ``"log_hyp"`` (E, D + 2) and ``"iK"`` (n, n E)
        (columns a n:(a + 1) n hold the matrix of output a), as returned by ``GPModel.moment_inputs()``
    n_pad : int >= n

    Returns
    -------
    dict with the same keys: ``X`` (n_pad, D) with the first row repeated, ``beta`` (n_pad, E) with zero
    rows, ``log_hyp`` unchanged, ``iK`` (n_pad, n_pad E) with each output's (n, n) block in the top left
    of its (n_pad, n_pad) block and zeros elsewhere.
    """
    for key in ("X", "beta", "log_hyp", "iK"):
        if key not in data:
            raise ValueError(f"data: expected a dict with key {key!r}, got keys {sorted(data)}")
    X = as_matrix("data['X']", data["X"])
    n, D = X.shape
    beta = as_matrix("data['beta']", data["beta"], n)
    E = beta.shape[1]
    log_hyp = as_matrix("data['log_hyp']", data["log_hyp"], E, D + 2)
    iK = as_matrix("data['iK']", data["iK"], n, n * E)
    if isinstance(n_pad, bool) or int(n_pad) != n_pad or n_pad < n:
        raise ValueError(f"n_pad: expected an integer >= n = {n}, got {n_pad!r}")
    n_pad = int(n_pad)
    Xp = np.concatenate([X, np.repeat(X[:1], n_pad - n, axis=0)])
    bp = np.zeros((n_pad, E))
    bp[:n] = beta
    iKp = np.zeros((n_pad, n_pad * E))
    for a in range(E):
        iKp[:n, a * n_pad : a * n_pad + n] = iK[:, a * n : (a + 1) * n]
    return {"X": Xp, "beta": bp, "log_hyp": log_hyp.copy(), "iK": iKp}
