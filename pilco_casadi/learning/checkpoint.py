"""Checkpoints of a learning run: everything needed to continue it exactly where it stopped.

After every trial (random trials included) :func:`pilco_casadi.learning.learner.learn` writes a checkpoint into the
run folder. A checkpoint is two files, both written atomically (a temporary file in the same folder, then
``os.replace``), holding only JSON and numeric or string arrays (no pickles):

``checkpoint.json`` (``"format": "pilco-casadi.checkpoint/1"``, strict JSON)
    ``complete_trials`` (int), ``data`` (name of the archive below) and ``data_sha256`` (its SHA-256),
    ``scenario`` (:meth:`~pilco_casadi.learning.scenarios.Scenario.to_dict`), ``settings`` (the
    :class:`~pilco_casadi.learning.settings.LearnSettings` as a nested dict), ``rng_state`` (the
    ``bit_generator.state`` dict of the run's :class:`numpy.random.Generator` at the trial boundary),
    ``experience_s`` (seconds of plant interaction so far, unrounded), ``records`` (one
    :class:`~pilco_casadi.learning.learner.TrialRecord` dict per trial), ``stop_reason`` (null, or why the run
    stopped before its last trial), ``has_log_hyp`` (whether a GP was trained yet), ``plant`` (null, or the
    identity of the FMU the trials ran on: ``{"fmu": name, "build_hash": ...}`` for a built-in plant,
    ``{"fmu": path, "sha256": ...}`` for an FMU file; a resume on another FMU is refused), ``extra`` (facts
    not needed to resume; the learner's ``wall_s``: wall time of the run up to this checkpoint, summed over
    the calls that ran its trials).

``checkpoint_XX.npz`` (``XX`` = ``complete_trials``; ``format`` = ``"pilco-casadi.checkpoint-data/1"``)
    ``theta`` (n_theta,), the policy parameters after the last policy search (the initial policy before
    the first); ``log_hyp`` (E, D + 2), the GP hyperparameters of the last training ((0, 0) when none);
    and for each trial ``k`` the arrays of its :class:`~pilco_casadi.plants.trajectory.Trajectory` under the
    keys ``trial_KK/<field>`` (``times``, ``states``, ``observed``, ``actions``, ``requested``,
    ``clipped``, ``costs`` with ``has_costs``, ``dt``, ``noise_std``, ``state_names``, ``action_names``,
    ``failed`` with ``has_failed``).

``checkpoint.json`` is the commit point: it is replaced only after its archive is complete on disk, and
it names that archive, which carries a new name at every trial. A run killed at any instant therefore
leaves the checkpoint of its last complete trial readable. Older archives are removed after the JSON
file has been replaced.

Both files, and the trial's other files given to :func:`write_checkpoint`, are verified after writing and
recorded in the folder's ``manifest.json`` in one two-phase commit
(:meth:`pilco_casadi._util.files.Manifest.commit`); :func:`read_checkpoint` verifies them against it before
reading them, and refuses a checkpoint missing a key or naming more trials than its archive holds.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pilco_casadi._util.files import (
    Manifest,
    StagedFile,
    json_text,
    npz_bytes,
    read_verified,
    remove_temporary_files,
    sha256_bytes,
    stage_bytes,
)
from pilco_casadi.errors import IntegrityError, InvalidArgumentError, PilcoError, RunFolderError
from pilco_casadi.plants.trajectory import Trajectory

__all__ = [
    "FORMAT",
    "DATA_FORMAT",
    "CHECKPOINT_FILE",
    "Checkpoint",
    "write_checkpoint",
    "read_checkpoint",
    "has_checkpoint",
    "remove_checkpoint",
    "remove_temporary_files",
    "generator_state",
    "generator_from_state",
    "differences",
    "check_compatible",
    "with_current_defaults",
    "current_layout",
    "wall_before",
    "trajectory_file_check",
]

FORMAT = "pilco-casadi.checkpoint/1"
DATA_FORMAT = "pilco-casadi.checkpoint-data/1"
CHECKPOINT_FILE = "checkpoint.json"
_DATA_GLOB = "checkpoint_*.npz"


@dataclass
class Checkpoint:
    """The state of a learning run at a trial boundary.

    Attributes
    ----------
    scenario : dict, the scenario as :meth:`~pilco_casadi.learning.scenarios.Scenario.to_dict` gives it
    settings : dict, the run settings (:class:`~pilco_casadi.learning.settings.LearnSettings` as a nested dict)
    records : list of dict, one :class:`~pilco_casadi.learning.learner.TrialRecord` dict per complete trial
    trajectories : list of Trajectory, the plant trajectories of the complete trials, in trial order
    theta : (n_theta,) array, the current policy parameters
    log_hyp : (E, D + 2) array or None, the hyperparameters of the last GP training (None before the first)
    rng_state : dict, ``bit_generator.state`` of the run's Generator after the last complete trial
    experience_s : float, seconds of plant interaction so far
    stop_reason : str or None, why the run stopped before its planned last trial (None: it did not)
    extra : dict, further JSON-serialisable facts about the run (not used to resume it)
    plant : dict or None, the identity of the FMU the trials ran on (see the module docstring)
    inducing : (M, D) array or None, the inducing inputs of the last GP training when its model was FITC (None
        otherwise, and in checkpoints written before they were kept): the start of the next FITC training with
        ``SparseGPSettings.warm_inducing``
    """

    scenario: dict[str, Any]
    settings: dict[str, Any]
    records: list[dict[str, Any]]
    trajectories: list[Trajectory]
    theta: np.ndarray
    log_hyp: np.ndarray | None
    rng_state: dict[str, Any]
    experience_s: float
    stop_reason: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] | None = None
    inducing: np.ndarray | None = None

    def __post_init__(self) -> None:
        if len(self.records) != len(self.trajectories):
            raise InvalidArgumentError(
                f"records: expected one record per trajectory ({len(self.trajectories)}), got {len(self.records)}"
            )
        theta = np.asarray(self.theta, dtype=float)
        if theta.ndim != 1 or not np.all(np.isfinite(theta)):
            raise InvalidArgumentError(f"theta: expected a finite (n_theta,) vector, got shape {theta.shape}")
        self.theta = theta
        if self.log_hyp is not None:
            log_hyp = np.asarray(self.log_hyp, dtype=float)
            if log_hyp.ndim != 2 or not np.all(np.isfinite(log_hyp)):
                raise InvalidArgumentError(f"log_hyp: expected a finite (E, D + 2) matrix, got shape {log_hyp.shape}")
            self.log_hyp = log_hyp
        if self.inducing is not None:
            inducing = np.asarray(self.inducing, dtype=float)
            if inducing.ndim != 2 or not np.all(np.isfinite(inducing)):
                raise InvalidArgumentError(f"inducing: expected a finite (M, D) matrix, got shape {inducing.shape}")
            if self.log_hyp is None:
                raise InvalidArgumentError(f"inducing: expected the inputs of the model of log_hyp, got shape "
                                           f"{inducing.shape} and no log_hyp")
            if inducing.shape[1] != self.log_hyp.shape[1] - 2:
                raise InvalidArgumentError(f"inducing: expected the inputs of the model of log_hyp, (M, D) with D = "
                                           f"{self.log_hyp.shape[1] - 2}, got shape {inducing.shape}")
            self.inducing = inducing

    @property
    def complete_trials(self) -> int:
        """Number of trials recorded in the checkpoint."""
        return len(self.trajectories)


# -- random generator state ----------------------------------------------------------------------


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """The JSON-serialisable state of a Generator (a deep copy of ``rng.bit_generator.state``).

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    dict
        Plain ints and strings (``json.dumps`` writes the 128-bit PCG64 state exactly as an integer).
    """
    if not isinstance(rng, np.random.Generator):
        raise InvalidArgumentError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return _plain(copy.deepcopy(rng.bit_generator.state))


def generator_from_state(state: dict[str, Any]) -> np.random.Generator:
    """A Generator continuing exactly from a state given by :func:`generator_state`.

    Parameters
    ----------
    state : dict with ``"bit_generator"`` naming a numpy bit generator (e.g. ``"PCG64"``)

    Returns
    -------
    numpy.random.Generator

    Raises
    ------
    ValueError
        If the state does not name a known bit generator or numpy rejects it.
    """
    if not isinstance(state, dict) or "bit_generator" not in state:
        raise InvalidArgumentError(f"rng_state: expected a bit_generator.state dict, got {type(state).__name__}")
    name = state["bit_generator"]
    cls = getattr(np.random, str(name), None)
    if not (isinstance(cls, type) and issubclass(cls, np.random.BitGenerator)):
        raise InvalidArgumentError(f"rng_state: expected a numpy bit generator name such as 'PCG64', got {name!r}")
    bitgen = cls()
    try:
        bitgen.state = copy.deepcopy(state)
    except (TypeError, ValueError, KeyError) as exc:
        raise InvalidArgumentError(f"rng_state: numpy rejected the {name} state: {exc}") from exc
    return np.random.Generator(bitgen)


def _plain(value: Any) -> Any:
    """Nested dicts/lists with numpy scalars and arrays turned into Python ints, floats and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# -- files ------------------------------------------------------------------------------------------


def _trajectory_arrays(prefix: str, tr: Trajectory) -> dict[str, np.ndarray]:
    return {
        f"{prefix}/times": tr.times,
        f"{prefix}/states": tr.states,
        f"{prefix}/observed": tr.observed,
        f"{prefix}/actions": tr.actions,
        f"{prefix}/requested": tr.requested,
        f"{prefix}/clipped": tr.clipped,
        f"{prefix}/has_costs": np.array(tr.costs is not None),
        f"{prefix}/costs": tr.costs if tr.costs is not None else np.zeros(0),
        f"{prefix}/dt": np.array(tr.dt),
        f"{prefix}/noise_std": np.array(tr.noise_std),
        f"{prefix}/state_names": np.array(tr.state_names, dtype=str).reshape(-1),
        f"{prefix}/action_names": np.array(tr.action_names, dtype=str).reshape(-1),
        f"{prefix}/has_failed": np.array(tr.failed is not None),
        f"{prefix}/failed": np.array("" if tr.failed is None else tr.failed),
    }


def _trajectory_from(data: Any, prefix: str) -> Trajectory:
    g = lambda name: data[f"{prefix}/{name}"]  # noqa: E731
    return Trajectory(
        times=g("times"),
        states=g("states"),
        observed=g("observed"),
        actions=g("actions"),
        requested=g("requested"),
        clipped=g("clipped"),
        costs=g("costs") if bool(g("has_costs")) else None,
        dt=float(g("dt")),
        state_names=tuple(g("state_names").tolist()),
        action_names=tuple(g("action_names").tolist()),
        noise_std=float(g("noise_std")),
        failed=str(g("failed")) if bool(g("has_failed")) else None,
    )


def _data_name(k: int) -> str:
    return f"checkpoint_{k:02d}.npz"


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))


def trajectory_file_check(tr: Trajectory) -> Callable[[Path], None]:
    """A read-back check of a ``Trajectory.save`` file for :func:`~pilco_casadi._util.files.stage_file`:
    the file loads and holds exactly the arrays of ``tr``."""
    expected = _trajectory_arrays("t", tr)

    def check(path: Path) -> None:
        try:
            back = _trajectory_arrays("t", Trajectory.load(path))
        except (OSError, ValueError, KeyError) as exc:
            raise IntegrityError(f"the trajectory written cannot be read back ({exc})") from exc
        for key, value in expected.items():
            if not _same_array(value, back[key]):
                raise IntegrityError(f"the trajectory read back differs from the one written ({key.split('/')[1]})")

    return check


def write_checkpoint(folder: str | Path, checkpoint: Checkpoint, *, files: Sequence[StagedFile] = (),
                     manifest: Manifest | None = None) -> Path:
    """Write a checkpoint into ``folder`` atomically (layout in the module docstring), with the trial's files.

    Parameters
    ----------
    folder : str or Path, the run folder (created if missing)
    checkpoint : Checkpoint
    files : further verified files of the same trial (trajectory, prediction, policy, summary), renamed into
        place before the checkpoint in one commit of the manifest
    manifest : the folder's manifest as its writer holds it (default: the one on disk)

    Returns
    -------
    Path
        The ``checkpoint.json`` written.

    Raises
    ------
    InvalidArgumentError
        When a JSON value is not finite (naming its key).
    IntegrityError
        When a file read back differs from what was written (a full disk); the previous checkpoint stays.
    """
    if not isinstance(checkpoint, Checkpoint):
        raise InvalidArgumentError(f"checkpoint: expected a Checkpoint, got {type(checkpoint).__name__}")
    folder = Path(folder)
    json_path = folder / CHECKPOINT_FILE
    staged: list[StagedFile] = list(files)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        manifest = Manifest.open(folder) if manifest is None else manifest
        k = checkpoint.complete_trials
        arrays: dict[str, np.ndarray] = {
            "format": np.array(DATA_FORMAT),
            "theta": checkpoint.theta,
            "log_hyp": checkpoint.log_hyp if checkpoint.log_hyp is not None else np.zeros((0, 0)),
            **({"inducing": checkpoint.inducing} if checkpoint.inducing is not None else {}),
        }
        for i, tr in enumerate(checkpoint.trajectories):
            arrays.update(_trajectory_arrays(f"trial_{i:02d}", tr))
        data = stage_bytes(folder / _data_name(k), npz_bytes(arrays))
        staged.append(data)
        meta = {
            "format": FORMAT,
            "complete_trials": k,
            "data": data.name,
            "data_sha256": data.sha256,
            "scenario": _plain(checkpoint.scenario),
            "settings": _plain(checkpoint.settings),
            "rng_state": _plain(checkpoint.rng_state),
            "experience_s": float(checkpoint.experience_s),
            "stop_reason": checkpoint.stop_reason,
            "has_log_hyp": checkpoint.log_hyp is not None,
            "plant": _plain(checkpoint.plant),
            "records": _plain(checkpoint.records),
            "extra": _plain(checkpoint.extra),
        }
        staged.append(stage_bytes(json_path, json_text(meta, str(json_path)).encode()))
    except BaseException:
        for f in staged:
            f.discard()
        raise
    old = [p.name for p in folder.glob(_DATA_GLOB) if p.name != data.name]
    manifest.commit(staged, remove=old)
    return json_path


def has_checkpoint(folder: str | Path) -> bool:
    """Whether ``folder`` holds a ``checkpoint.json``.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    bool
    """
    return (Path(folder) / CHECKPOINT_FILE).is_file()


def remove_checkpoint(folder: str | Path) -> None:
    """Delete the checkpoint files of ``folder`` (the JSON file first, so no half checkpoint remains) and
    their entries in its manifest.

    Parameters
    ----------
    folder : str or Path
    """
    folder = Path(folder)
    names = [CHECKPOINT_FILE, *(p.name for p in folder.glob(_DATA_GLOB))]
    for name in names:
        (folder / name).unlink(missing_ok=True)
    manifest = Manifest.read(folder)
    if manifest is not None:
        manifest.forget(names)


_REQUIRED_KEYS = ("complete_trials", "data", "data_sha256", "scenario", "settings", "rng_state", "experience_s",
                  "has_log_hyp", "records")


def _read_meta(json_path: Path, manifest: Manifest | None) -> dict[str, Any]:
    """The verified, parsed ``checkpoint.json`` with its required keys checked."""
    raw = read_verified(json_path, manifest)
    try:
        meta = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidArgumentError(
            f"{json_path}: expected a JSON checkpoint ({FORMAT}), got unreadable JSON: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise InvalidArgumentError(f"{json_path}: expected format {FORMAT!r}, got {got!r}")
    missing = [key for key in _REQUIRED_KEYS if key not in meta]
    if missing:
        raise RunFolderError(f"{json_path}: damaged checkpoint, missing key {missing[0]!r}")
    k = meta["complete_trials"]
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise RunFolderError(f"{json_path}: damaged checkpoint, complete_trials is {k!r}, expected an integer >= 0")
    if not isinstance(meta["records"], list) or len(meta["records"]) != k:
        got = len(meta["records"]) if isinstance(meta["records"], list) else type(meta["records"]).__name__
        raise RunFolderError(f"{json_path}: damaged checkpoint, records holds {got} trials, complete_trials {k}")
    return meta


def read_checkpoint(folder: str | Path) -> Checkpoint:
    """Read the checkpoint of a run folder, verified against its manifest first.

    Parameters
    ----------
    folder : str or Path, a run folder written by :func:`pilco_casadi.learning.learner.learn`

    Returns
    -------
    Checkpoint

    Raises
    ------
    FileNotFoundError
        If the folder has no ``checkpoint.json`` or the archive it names is missing.
    IntegrityError
        If a file differs from its entry in the folder's manifest or the archive from ``data_sha256``.
    RunFolderError
        If the checkpoint misses a key or names more trials than its archive holds.
    InvalidArgumentError
        If a file has another format or the contents are inconsistent.
    """
    folder = Path(folder)
    json_path = folder / CHECKPOINT_FILE
    if not json_path.is_file():
        raise FileNotFoundError(f"resume: no {CHECKPOINT_FILE} in {folder} (no trial of a run was completed there)")
    manifest = Manifest.read(folder)
    meta = _read_meta(json_path, manifest)
    data_path = folder / str(meta["data"])
    if not data_path.is_file():
        raise FileNotFoundError(f"{json_path}: the archive it names, {data_path.name}, is missing")
    raw = read_verified(data_path, manifest)
    digest = sha256_bytes(raw)
    if digest != meta["data_sha256"]:
        raise IntegrityError(
            f"{data_path}: expected SHA-256 {meta['data_sha256']} (from {json_path.name}), got {digest}")
    k = int(meta["complete_trials"])
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            if "format" not in data.files or str(data["format"]) != DATA_FORMAT:
                raise InvalidArgumentError(f"{data_path}: expected format {DATA_FORMAT!r}")
            held = sum(1 for name in data.files if name.startswith("trial_") and name.endswith("/times"))
            if k > held:
                raise RunFolderError(f"{json_path}: damaged checkpoint, complete_trials is {k} but "
                                     f"{data_path.name} holds {held} trials")
            theta = np.array(data["theta"])
            log_hyp = np.array(data["log_hyp"]) if meta["has_log_hyp"] else None
            inducing = np.array(data["inducing"]) if "inducing" in data.files else None
            trajectories = [_trajectory_from(data, f"trial_{i:02d}") for i in range(k)]
    except PilcoError:
        raise
    except KeyError as exc:
        raise RunFolderError(f"{data_path}: damaged checkpoint archive, missing array {exc.args[0]!r}") from exc
    except (ValueError, OSError) as exc:  # an archive NumPy cannot read, or arrays a Trajectory refuses
        raise RunFolderError(f"{data_path}: damaged checkpoint archive ({exc})") from exc
    return Checkpoint(
        scenario=meta["scenario"],
        settings=meta["settings"],
        records=list(meta["records"]),
        trajectories=trajectories,
        theta=theta,
        log_hyp=log_hyp,
        rng_state=meta["rng_state"],
        experience_s=float(meta["experience_s"]),
        stop_reason=meta.get("stop_reason"),
        extra=dict(meta.get("extra") or {}),
        plant=meta.get("plant"),
        inducing=inducing,
    )


# -- compatibility ----------------------------------------------------------------------------------


def differences(saved: Any, current: Any, path: str = "") -> list[str]:
    """Where two JSON-like values differ, as ``"key.sub: saved X, now Y"`` lines.

    Both values are compared after a JSON round trip, so tuples equal lists and numpy arrays equal
    their lists; floats are compared exactly.

    Parameters
    ----------
    saved, current : JSON-serialisable values (dicts, lists, numbers, strings, None)
    path : prefix of the reported keys

    Returns
    -------
    list of str, empty when the values are equal
    """
    a = json.loads(json.dumps(_plain(saved)))
    b = json.loads(json.dumps(_plain(current)))
    return _diff(a, b, path)


def _diff(a: Any, b: Any, path: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else str(key)
            if key not in a:
                out.append(f"{sub}: not in the checkpoint, now {b[key]!r}")
            elif key not in b:
                out.append(f"{sub}: saved {a[key]!r}, now missing")
            else:
                out.extend(_diff(a[key], b[key], sub))
        return out
    if a != b:
        return [f"{path or 'value'}: saved {_short(a)}, now {_short(b)}"]
    return []


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_compatible(checkpoint: Checkpoint, scenario: dict[str, Any], settings: dict[str, Any]) -> None:
    """Raise when a checkpoint belongs to another scenario or other settings than the ones given.

    Parameters
    ----------
    checkpoint : Checkpoint
    scenario : dict, :meth:`~pilco_casadi.learning.scenarios.Scenario.to_dict` of the scenario to resume with
    settings : dict, the run settings to resume with (same layout as ``checkpoint.settings``)

    Raises
    ------
    ValueError
        Listing every differing key with its saved and its current value; its ``differences`` attribute holds
        them as :func:`differences` gives them (``"scenario.centres: saved 50, now 30"``), and its
        ``saved_settings`` the checkpoint's settings as compared.

    Notes
    -----
    The number of learned trials is compared as the run's own N, ``settings["trials"]`` or, when that is
    None, the scenario's default ``scenario["trials"]``: a run stays the same run whichever of the two
    named N (e.g. after a scenario's default changed to the N the run was given explicitly). Without a
    compete limit (``stall.compete_limit`` 0 on both sides) its share ``stall.compete_close`` changes nothing,
    and is not compared: a cart-pole run made before its learn defaults set both continues with
    ``--compete-limit 0`` alone.
    """
    saved_sc, saved_st = _learned_trials_in_settings(checkpoint.scenario, checkpoint.settings)
    now_sc, now_st = _learned_trials_in_settings(scenario, settings)
    saved_st, now_st = _without_unused_share(saved_st, now_st)
    diff = differences(saved_sc, now_sc, "scenario") + differences(saved_st, now_st, "settings")
    if diff:
        err = InvalidArgumentError(
            "resume: the checkpoint was written with another scenario or other settings; a resumed run must use "
            "the same ones to continue the same run. Differences: " + "; ".join(diff)
        )
        err.differences = diff  # type: ignore[attr-defined]
        err.saved_settings = saved_st  # type: ignore[attr-defined]  # the run's values, for a hint to resume it
        raise err


def _without_unused_share(saved: dict[str, Any], now: dict[str, Any]) -> tuple[dict, dict]:
    """Copies without ``stall.compete_close`` when neither side has a compete limit (the share is then unused)."""
    stalls = [d.get("stall") for d in (saved, now)]
    if not all(isinstance(st, dict) and st.get("compete_limit", 0) == 0 for st in stalls):
        return saved, now

    def strip(d: dict[str, Any]) -> dict[str, Any]:
        return {**d, "stall": {k: v for k, v in d["stall"].items() if k != "compete_close"}}

    return strip(saved), strip(now)


def _learned_trials_in_settings(scenario: dict[str, Any], settings: dict[str, Any]) -> tuple[dict, dict]:
    """Copies with the run's number of learned trials in ``settings["trials"]`` and none in the scenario."""
    scenario, settings = dict(scenario), dict(settings)
    if "trials" in scenario:
        default = scenario.pop("trials")
        if settings.get("trials") is None:
            settings["trials"] = default
    return scenario, settings


def with_current_defaults(ck: Checkpoint) -> Checkpoint:
    """The checkpoint with its scenario and settings completed by the defaults of fields added since it was
    written (a field's default keeps the behaviour from before it existed, so the run is the same run)."""
    scenario, settings = current_layout(ck.scenario, ck.settings)
    return dataclasses.replace(ck, scenario=scenario, settings=settings)


def current_layout(scenario: dict[str, Any], settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A stored scenario and settings (``Scenario.to_dict`` and ``LearnSettings.to_dict`` of any version) in
    today's layout, completed by the defaults of fields added since (validated: raises as ``from_dict`` does)."""
    from pilco_casadi.learning.scenarios import Scenario
    from pilco_casadi.learning.settings import LearnSettings

    return Scenario.from_dict(scenario).to_dict(), LearnSettings.from_dict(settings).to_dict()


def wall_before(ck: Checkpoint, out: Path) -> float:
    """Wall time of the calls that ran the checkpoint's trials.

    Checkpoints record it (``extra["wall_s"]``); for one written before they did, the run's
    ``summary.json`` gives it when it describes the same trials, else the sum of the trials' own wall
    times (GP training, policy search, plant trial; a lower bound, without model building).
    """
    if "wall_s" in ck.extra:
        return float(ck.extra["wall_s"])
    try:
        summary = json.loads((out / "summary.json").read_text())
        if len(summary["trials"]) == ck.complete_trials:
            return float(summary["wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return float(sum(r.get("gp_wall_s", 0.0) + r.get("search_wall_s", 0.0) + r.get("trial_wall_s", 0.0)
                     for r in ck.records))
