"""The run folder of a learning run: which files are a run's, whether a folder can take a new run, moving an
old run aside, and the policy file's bytes.

A folder **holds a run** when it has any of the files a run writes (:data:`RUN_FILES`: the checkpoint, trial and
prediction archives, ``policy.casadi`` (``mpc.casadi`` of a GP-MPC run), ``summary.json``, ``manifest.json``). A new
run is never started into such a folder unless asked to overwrite it; then :func:`move_aside` moves the run's files
and what the package wrote beside them (:data:`RUN_OUTPUTS`: pictures, exported code and FMU) into a new sibling
folder ``<name>.old-<YYYYmmdd-HHMMSS>``; files of other origin (notes, data of one's own) stay where they are. The
old run is moved, not deleted: an overwrite asked for by mistake loses nothing, the move is a rename per file (no
copy, however large the run), and the user removes the old folder when sure.

Every file of a run is written through the folder's manifest (:class:`~pilco_casadi._util.files.Manifest`),
so :func:`~pilco_casadi._util.files.read_verified` can check it before it is parsed.
"""

from __future__ import annotations

import fnmatch
import os
import time
from pathlib import Path

import casadi as ca

from pilco_casadi._util.files import MANIFEST_FILE
from pilco_casadi.errors import RunFolderError

__all__ = ["RUN_FILES", "RUN_OUTPUTS", "run_files", "check_run_folder", "move_aside", "policy_bytes",
           "policy_from_bytes", "plant_identity", "plant_change"]

RUN_FILES = ("checkpoint.json", "checkpoint_*.npz", "trial_*.npz", "prediction_*.npz", "policy.casadi",
             "mpc.casadi", "summary.json", MANIFEST_FILE)
"""Name patterns of the files a learning run writes into its folder."""

RUN_OUTPUTS = ("learning_curve.png", "final_trial.png", "success_rate.png", "poles.png", "policy.c", "policy.h",
               "policy.so", "policy.fmu")
"""Files the package writes into a run folder besides the run's own (``plot_run``, ``check``, ``export``)."""


def run_files(folder: str | os.PathLike) -> list[str]:
    """Names of the run files in ``folder``.

    Parameters
    ----------
    folder : path-like

    Returns
    -------
    list of str, sorted; empty when the folder is missing or holds none of :data:`RUN_FILES`
    """
    try:
        names = sorted(p.name for p in Path(folder).iterdir() if p.is_file())
    except (FileNotFoundError, NotADirectoryError):
        return []
    return [n for n in names if any(fnmatch.fnmatchcase(n, pattern) for pattern in RUN_FILES)]


def check_run_folder(path: str | os.PathLike, what: str = "out_dir") -> Path:
    """Refuse a run-folder path that can never be one, before anything is written.

    Parameters
    ----------
    path : the folder (need not exist)
    what : the argument named in the error

    Returns
    -------
    Path

    Raises
    ------
    RunFolderError
        When ``path`` or one of its parents is a file, or the nearest existing folder cannot be written
        (checked with ``os.access``; the lock taken next is the real test).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RunFolderError(f"{what}: {p} is a file, expected a run folder")
    existing = p
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing != p and not existing.is_dir():
        raise RunFolderError(f"{what}: {existing} is a file, so the run folder {p} cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise RunFolderError(f"{what}: cannot write into {existing} (permission denied)")
    return p


def move_aside(folder: str | os.PathLike) -> Path:
    """Move the run files and :data:`RUN_OUTPUTS` of ``folder`` into a new sibling folder ``<name>.old-<timestamp>``.

    Parameters
    ----------
    folder : path-like, a run folder (its lock held by the caller)

    Returns
    -------
    Path, the folder now holding the old run

    Raises
    ------
    RunFolderError
        When the sibling folder cannot be created (nothing was moved then).
    """
    src = Path(folder)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        dest = src.with_name(f"{src.name}.old-{stamp}" + (f"-{k}" if k else ""))
        try:
            dest.mkdir()
            break
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunFolderError(f"{src}: cannot move the earlier run aside to {dest} ({exc.strerror})") from exc
    else:  # pragma: no cover - a thousand old runs in the same second
        raise RunFolderError(f"{src}: no free name to move the earlier run aside to")
    for name in [*run_files(src), *(n for n in RUN_OUTPUTS if (src / n).is_file())]:
        os.replace(src / name, dest / name)
    return dest


def policy_bytes(policy_fn: ca.Function) -> bytes:
    """The bytes of ``policy_fn`` as ``casadi.Function.save`` writes them, made in memory so that the file
    written can be compared with them.

    Parameters
    ----------
    policy_fn : casadi.Function, ``x`` (Dx, 1) -> ``u`` (U, 1)

    Returns
    -------
    bytes
        CasADi's serialisation (``casadi.StringSerializer``, the format of ``Function.save``: a file of these
        bytes loads with ``casadi.Function.load``).
    """
    s = ca.StringSerializer()
    s.pack(policy_fn)
    return s.encode().encode("ascii")


def policy_from_bytes(data: bytes, where: str) -> ca.Function:
    """The Function of :func:`policy_bytes`'s bytes.

    Parameters
    ----------
    data : bytes, verified beforehand (CasADi's deserialiser can crash on damaged input)
    where : the file named in errors

    Returns
    -------
    casadi.Function

    Raises
    ------
    InvalidArgumentError
        When the bytes are not a serialised Function.
    """
    from pilco_casadi.errors import InvalidArgumentError

    try:
        obj = ca.StringDeserializer(data.decode("ascii")).unpack()
    except (UnicodeDecodeError, RuntimeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InvalidArgumentError(f"path: {where} is not a serialised casadi.Function: {first}") from exc
    if not isinstance(obj, ca.Function):
        raise InvalidArgumentError(f"path: {where} is not a serialised casadi.Function (it holds a "
                                   f"{type(obj).__name__})")
    return obj


def plant_identity(fmu: str, path: str | os.PathLike) -> dict[str, str]:
    """What identifies the FMU a run's trials ran on, for its checkpoint.

    Parameters
    ----------
    fmu : the scenario's ``fmu`` (a built-in model name, or a path ending in ``.fmu``)
    path : the FMU file opened

    Returns
    -------
    dict
        ``{"fmu": name, "build_hash": ...}`` for a built-in plant: its FMU is rebuilt whenever its build hash
        changes (equations, metadata, builder, CasADi version), and a rebuild of the same model gives other
        zip bytes (time stamps in the archive, the compiler's output), so the build hash says whether it is
        the same plant and the bytes do not. ``{"fmu": path, "sha256": ...}`` for an FMU file: its bytes
        are all there is to compare.
    """
    from pilco_casadi._util.files import sha256_file
    from pilco_casadi.plants.build import stored_build_hash

    if not fmu.endswith(".fmu"):
        return {"fmu": fmu, "build_hash": str(stored_build_hash(path))}
    return {"fmu": str(fmu), "sha256": sha256_file(path)}


def plant_change(saved: dict[str, str] | None, now: dict[str, str] | None, path: str | os.PathLike) -> str | None:
    """Why a resume on the FMU ``now`` would continue on another plant than the checkpoint's ``saved``.

    Parameters
    ----------
    saved, now : :func:`plant_identity` of the checkpoint's FMU and of the one opened (None: unknown)
    path : the FMU file opened, named in the message

    Returns
    -------
    str or None
        The reason, naming the file; None when they are the same plant, or when the checkpoint predates plant
        identities.
    """
    if saved is None or now is None or saved == now:
        return None
    if "build_hash" in saved and "build_hash" in now and saved.get("fmu") == now.get("fmu"):
        return (f"{path}: the built-in FMU {now['fmu']!r} was rebuilt from another model or builder since the "
                f"checkpoint was written (build hash {saved['build_hash'][:12]}..., now {now['build_hash'][:12]}...)")
    if "sha256" in saved and "sha256" in now:
        return (f"{path}: the FMU file changed since the checkpoint was written (SHA-256 {saved['sha256'][:12]}..., "
                f"now {now['sha256'][:12]}...)")
    return f"{path}: another FMU than the checkpoint's ({saved}, now {now})"
