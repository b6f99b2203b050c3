"""Algorithm 1 of the paper: random trials, then GP learning, policy search and a trial on the plant, repeated.

A :class:`Learner` holds one learning run: its scenario and settings, and the run state as fields (trial
records, trajectories, policy parameters, GP hyperparameters, the random generator, the experience so far,
why it stopped). :meth:`Learner.run` runs the trials that remain; :meth:`Learner.random_trial` and
:meth:`Learner.learned_trial` run one each. :func:`learn` is ``Learner(...).run()``. A scenario's chance
constraints are held by the policy search (:mod:`pilco_casadi.learning.constraints`); with
``LearnSettings.controller = "mpc"`` GP-MPC on each trial's model runs the learned trials instead of a
searched policy (:mod:`pilco_casadi.learning.mpc`; the run folder then holds ``mpc.casadi``, no policy or
prediction files).

After every trial the learner writes into its run folder the trajectory (``trial_XX.npz``), the summary
(``summary.json``), the current policy (``policy.casadi``), for learned trials the prediction
(``prediction_XX.npz``), and a checkpoint (``checkpoint.json`` + ``checkpoint_XX.npz``, see
:mod:`pilco_casadi.learning.checkpoint`), so nothing is lost when a run stops early. Every file is written
under a temporary name, read back and compared with what was meant (size and SHA-256), and renamed into
place in one two-phase commit of the folder's ``manifest.json`` with the checkpoint
(:mod:`pilco_casadi._util.files`), which the loaders verify before they parse a file.
``Learner(..., resume=True)`` continues a run from its last complete trial and gives the same result as an
uninterrupted run.

The run folder: a learner locks it for as long as it writes there (:class:`~pilco_casadi._util.lock.FolderLock`:
a second learner into it is refused, naming the holder), never starts a new run into a folder holding
another one unless ``overwrite=True`` (which moves the old run aside, see
:mod:`pilco_casadi.learning.runfolder`), and checks everything it can (settings, the FMU opened and its start
state settable, the folder usable, the checkpoint and the FMU of a resumed run) before it touches a file.

Determinism: every random draw (initial policy, start states, random actions, measurement noise) comes from
one ``numpy.random.Generator`` seeded with ``LearnSettings.seed``, in a fixed order, and GP training and
policy search are deterministic. The same seed and settings therefore give bit-identical trajectories and
policies on the same machine, provided no wall-time cap (``PolicySearchSettings.max_time_s``) cuts a
search short, since where a time cap stops depends on the machine's load.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import casadi as ca
import numpy as np

from pilco_casadi._util.files import (
    Manifest,
    StagedFile,
    json_text,
    npz_bytes,
    read_verified,
    stage_bytes,
    stage_file,
)
from pilco_casadi._util.lock import LOCK_FILE, FolderLock
from pilco_casadi.errors import (
    InvalidArgumentError,
    NonFiniteObjectiveError,
    PlantError,
    PlantTimeoutError,
    RunFolderError,
)
from pilco_casadi.gp import SparseGPModel, fit_dynamics_model
from pilco_casadi.learning import checkpoint as _checkpoint
from pilco_casadi.learning import constraints as _constraints
from pilco_casadi.learning import evaluation as _evaluation
from pilco_casadi.learning import handover as _handover
from pilco_casadi.learning import multistart as _multistart
from pilco_casadi.learning import runfolder as _runfolder
from pilco_casadi.learning.mpc import MPCController
from pilco_casadi.learning.objective import (
    ValueProblem,
    exploration_weight,
    horizon_structure,
    stacked_blocks,
    training_data,
    value_problem,
)
from pilco_casadi.learning.scenarios import Scenario, is_solved, open_plant
from pilco_casadi.learning.search import Constraints, minimise
from pilco_casadi.learning.settings import ROBUST_RATE, LearnSettings
from pilco_casadi.moments import blocks as _moments
from pilco_casadi.moments import horizon as _horizon

__all__ = ["TrialRecord", "LearningResult", "Learner", "learn", "SEARCH_STARTS", "compete_limit_trial"]

SEARCH_STARTS = ("previous", "stall", "fresh", "perturbed", "kept")
"""Where a learned trial's policy search started: the current policy (the initial one before the first
search), a fresh initial policy after a stall, a fresh initial policy because the objective was not finite
at the current one, or nowhere (the objective was not finite at either start: the current policy is kept).
With several starts (``LearnSettings.starts``, :mod:`pilco_casadi.learning.multistart`) it is the winning
start's: the current policy, one of the fresh initial policies, a perturbed copy of the current policy
(``"perturbed"``), or ``"stall"`` whenever the searches were a restart on a stall, whichever new start won
(the record's ``search_message`` names the winner), ``"previous"`` when the current policy won such a search
(``StallSettings.mode = "compete"``); ``"kept"`` when no start could search."""


@dataclass
class TrialRecord:
    """One trial of a learning run (JSON-serialisable).

    ``predicted_cost`` and ``actual_cost`` are sums over t = 1..T of the expected (moment matching) and the
    immediate (true state) costs; ``predicted_cost`` is None for random trials, where nothing was
    predicted. ``predicted_lost_s`` is the time in the trial at which the prediction loses track of an
    angle (its standard deviation exceeds pi/2, :func:`pilco_casadi.moments.horizon.lost_track_step`); None
    when it tracks every angle to the end of the horizon, for random trials and for scenarios without
    angles. A run that learns pushes it later trial by trial; one that stalls repeats it. ``search_start``
    is one of :data:`SEARCH_STARTS` (None for random trials). For a scenario with chance constraints,
    ``predicted_outside_p`` is the largest predicted probability (the Gaussian tail mass) of being outside a
    constraint's bounds at a step 1..T (None for random trials), and ``steps_outside`` the number of the
    trial's true states, t = 0..T, outside a bound; both None without constraints. A trial under GP-MPC
    (``LearnSettings.controller = "mpc"``) has no policy search and no horizon prediction: its
    ``predicted_cost`` is None, ``search_wall_s`` and ``search_iterations`` sum its control steps' solves, and
    ``mpc`` holds :meth:`~pilco_casadi.learning.mpc.MPCController.summary` (solve times, fallbacks).
    ``success_rate`` is the share of solved rollouts among the fresh evaluation rollouts of the trial's policy
    (``LearnSettings.evaluation``; None when not evaluated, for random trials and for GP-MPC trials),
    ``evaluation_wall_s`` their wall time (s; not in ``trial_wall_s``). With the LQR hand-over
    (``LearnSettings.handover``), ``handover`` holds :meth:`~pilco_casadi.learning.handover.Handover.summary` and
    ``steps``, the trial's steps that ran the LQR, or ``used`` False and the ``reason`` there was none; None when
    the hand-over is off and for random trials. ``horizon_steps`` is the number of steps the trial's policy
    search predicted, and ``predicted_end_cost`` the predicted immediate cost at its last step; the trial ran
    ``horizon_steps`` steps (fewer when the plant failed), fewer than the scenario's under its horizon curriculum
    (``Scenario.horizon_start_s``); both None for random and GP-MPC trials and in records written before they
    existed. ``compete_gap``, for a competing search on a stall that the current policy (or a perturbed copy)
    won, is how far below the best fresh start's objective the winner's ended, as a share of the fresh one's
    (``StallSettings.compete_close``); None otherwise and in records written before it existed.
    ``search_spread`` is k of the start distribution N(mu0, k S0) that the trial's policy search predicted from
    (:meth:`~pilco_casadi.learning.scenarios.Scenario.search_spread`); None for random and GP-MPC trials and in
    records written before it existed (whose searches predicted from the scenario's ``start_spread``).
    ``widening``, for a trial that searched from the wider start under ``Scenario.solved_spread_keep``, holds the
    predicted costs from N(mu0, ``start_spread`` S0) on the trial's model of the policy the search started from
    (``before``) and of the one it found (``after``), and whether that search was executed (``kept``); when it was
    not, the trial searched again from the scenario's start, and ``search_spread`` is that start's. Under
    ``Scenario.widen_swing_up``, for a trial whose search from the scenario's start found a swing-up and searched
    again from the wider start within the trial, ``before`` is that swing-up's cost, ``after`` the wider search's
    (both from N(mu0, ``start_spread`` S0)), ``kept`` whether the wider search's policy was executed (else the
    swing-up was), and ``from_swing_up`` is True. None otherwise.
    """

    index: int
    kind: str
    steps: int
    experience_s: float
    actual_cost: float
    predicted_cost: float | None
    solved: bool
    exploration_b: float | None = None
    gp_wall_s: float = 0.0
    search_wall_s: float = 0.0
    search_iterations: int = 0
    search_message: str = ""
    trial_wall_s: float = 0.0
    failed: str | None = None
    predicted_lost_s: float | None = None
    search_start: str | None = None
    success_rate: float | None = None
    evaluation_wall_s: float = 0.0
    predicted_outside_p: float | None = None
    steps_outside: int | None = None
    mpc: dict[str, Any] | None = None
    handover: dict[str, Any] | None = None
    horizon_steps: int | None = None
    predicted_end_cost: float | None = None
    compete_gap: float | None = None
    search_spread: float | None = None
    widening: dict[str, Any] | None = None

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrialRecord:
        """A record of a checkpoint, including those written before ``search_start`` existed (it is then
        read from the message those runs wrote)."""
        d = dict(data)
        if "search_start" not in d and d.get("kind") == "learned":
            message = str(d.get("search_message", ""))
            d["search_start"] = ("stall" if message.startswith("restarted from a fresh initial policy on a stall")
                                 else "fresh" if message.startswith("restarted from a fresh initial policy (")
                                 else "kept" if message.startswith("skipped") else "previous")
        return cls(**d)

    def horizon(self, full: int) -> int:
        """The steps the trial's policy search predicted: ``horizon_steps``, or ``full`` (the scenario's steps) for
        records without it."""
        return self.horizon_steps if self.horizon_steps is not None else full

    def whole_horizon(self, steps: int) -> bool:
        """Whether the trial's policy search predicted the scenario's whole horizon of ``steps`` steps (not a
        shorter trial of a horizon curriculum); True for records without ``horizon_steps``."""
        return self.horizon_steps is None or self.horizon_steps >= steps


@dataclass
class LearningResult:
    """Outcome of a learning run.

    Attributes
    ----------
    scenario : the scenario
    trials : one record per trial, random trials first
    trajectories : the plant trajectories, in trial order
    theta : (n_theta,) final policy parameters (layout of the scenario's policy object)
    policy : casadi.Function ``x`` (Dx,) -> ``u`` (U,), the bounded (squashed) final policy
    out_dir : where the files were written (None if nowhere)
    wall_s : wall time of the run; for a resumed run, summed over the calls that ran its trials (each call
        counted up to its last complete trial or its end; a resume that runs no new trial adds nothing)
    stop_reason : None when every planned trial ran; otherwise why the run stopped early (solved with
        ``stop_when_solved``, a plant failure with ``on_plant_failure = "stop"``, no training data)
    resumed_from : number of trials read from the checkpoint when the run was resumed, else None
    """

    scenario: Scenario
    trials: list[TrialRecord]
    trajectories: list[Any]
    theta: np.ndarray
    policy: ca.Function
    out_dir: Path | None
    wall_s: float
    stop_reason: str | None = None
    resumed_from: int | None = None

    @property
    def solved(self) -> bool:
        return any(t.solved for t in self.trials)

    @property
    def experience_to_solve_s(self) -> float | None:
        for t in self.trials:
            if t.solved:
                return t.experience_s
        return None

    @property
    def experience_to_robust_s(self) -> float | None:
        """Experience up to the first learned trial whose policy was robust in its evaluation (None when none
        was, or the run evaluated nothing: ``LearnSettings.evaluation``)."""
        t = _first_robust(self.trials)
        return None if t is None else t.experience_s


def _first_robust(records: list[TrialRecord]) -> TrialRecord | None:
    return next((r for r in records if _evaluation.is_robust(r.success_rate)), None)


def _initial_policy(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """A fresh initial policy for the scenario's start distribution (draws from ``rng``)."""
    m, s, _ = _moments.augment_moments(scenario.mu0, scenario.S0, scenario.angles)  # identity without angles
    pi = scenario.policy_inputs
    trig = [k for k, i in enumerate(pi) if i >= scenario.Dx]  # sin/cos inputs
    theta = scenario.policy_object().initial(m[pi], s[np.ix_(pi, pi)], scenario.u_max, rng, trig_inputs=trig)
    return np.asarray(theta, dtype=float).ravel()


def _random_actions(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random actions within the bounds, one row per step."""
    return rng.uniform(-scenario.u_max, scenario.u_max, size=(scenario.steps, scenario.U))


def _progress(rec: TrialRecord) -> bool:
    """Whether a learned trial ends a stall: its policy judged robust when the run judged it (a solved trial
    whose policy fails in more than a tenth of the fresh rollouts is no way out of a plateau that the robust rule
    stops at), else the trial solved."""
    return _evaluation.is_robust(rec.success_rate) if rec.success_rate is not None else rec.solved


def _stall(records: list[TrialRecord], settings: LearnSettings, steps: int | None = None,
           full: int | None = None) -> str | None:
    """Why the next search, over a horizon of ``steps`` (the scenario's: ``full``), restarts on a stall (see
    :class:`~pilco_casadi.learning.settings.StallSettings`), or None when it does not. Only the trials of the same
    horizon count: predicted costs over other horizons are sums over other numbers of steps (``steps`` None:
    every trial had the scenario's horizon)."""
    k = settings.stall.trials
    if k == 0:
        return None
    learned = [r for r in records if r.kind == "learned"]
    restarts = [i for i, r in enumerate(learned) if r.search_start == "stall"]
    recent = learned[restarts[-1] + 1 if restarts else 0:]
    other = [] if steps is None else [i for i, r in enumerate(recent) if (r.horizon_steps or full) != steps]
    recent = recent[other[-1] + 1 if other else 0:][-k:]
    if len(recent) < k or any(_progress(r) or r.predicted_cost is None for r in recent):
        return None
    costs = [r.predicted_cost for r in recent if r.predicted_cost is not None]  # all of them (checked above)
    span = max(costs) - min(costs)
    if span > settings.stall.tolerance:
        return None
    return (f"the predicted costs of trials {recent[0].index}-{recent[-1].index} span {span:.3f} "
            f"<= {settings.stall.tolerance:g}")


def _competes_lost(records: list[TrialRecord], settings: LearnSettings, full: int | None = None) -> int:
    """The competing searches on a stall (``stall.mode = "compete"``) that the current policy or a perturbed copy
    of it won by less than ``stall.compete_close`` of the fresh objective, in a row up to the last learned trial
    (see ``StallSettings.compete_limit``): a learned trial whose search was not on a stall, whose stall search
    restarted, or whose current policy won by more, ends the row."""
    row = 0
    for i, rec in enumerate(records):
        if rec.kind != "learned":
            continue
        on_stall = _stall(records[:i], settings, rec.horizon_steps or full, full) is not None
        close = rec.compete_gap is not None and rec.compete_gap < settings.stall.compete_close
        row = row + 1 if on_stall and rec.search_start in ("previous", "perturbed") and close else 0
    return row


def _limit_restarts(records: list[TrialRecord], settings: LearnSettings, full: int | None = None) -> bool:
    """Whether the compete limit (``stall.compete_limit``) turns the next search, if it is on a stall, into a
    fresh restart: the current policy won the last ``compete_limit`` competing searches by little."""
    limit = settings.stall.compete_limit
    return settings.stall.mode == "compete" and bool(limit) and _competes_lost(records, settings, full) >= limit


def compete_limit_trial(records: list[TrialRecord], settings: LearnSettings, full: int | None = None) -> int | None:
    """The index of the first learned trial whose search on a stall the compete limit of ``settings`` turns into a
    fresh restart, replaying ``records`` as the learner decides (``full``: the scenario's steps); None when no
    trial's is. For the records of a run made with the same settings but no limit (or one that never fired), the
    trials before that index are those the run with this limit makes, bit for bit: the limit changes nothing before
    it fires, so a limit can be checked against finished runs without making them again."""
    for i, rec in enumerate(records):
        if rec.kind != "learned" or _stall(records[:i], settings, rec.horizon_steps or full, full) is None:
            continue
        if _limit_restarts(records[:i], settings, full):
            return rec.index
    return None


def widening_trial(scenario: Scenario, records: list[TrialRecord]) -> TrialRecord | None:
    """The learned trial of ``records`` that started the wider search of ``scenario.solved_start_spread`` for the
    trials after it (the first one :meth:`~pilco_casadi.learning.scenarios.Scenario.widens_search` says so of, over
    its own horizon), or None. Without ``Scenario.widen_swing_up`` the rule (``solved_spread_rate``,
    ``solved_spread_cost``) decides nothing else, so two such scenarios that differ only in it make the same run up
    to the trial after the first one at which they disagree: finished runs say where another rule would change
    them. With ``widen_swing_up``, ``solved_spread_cost`` also decides which trials widen their own swing-up."""
    for rec in records:
        cost, steps = _cost_from_start(scenario, rec), rec.horizon(scenario.steps)
        if rec.kind == "learned" and scenario.widens_search(rec.solved, rec.success_rate, cost, steps):
            return rec
    return None


def _cost_from_start(scenario: Scenario, rec: TrialRecord) -> float | None:
    """The predicted cost of the trial's executed policy from N(mu0, ``start_spread`` S0): the record's, or, for a
    swing-up searched again from the wider start within the trial (``Scenario.widen_swing_up``), its widening's
    ``after``."""
    widening = rec.widening or {}
    if widening.get("from_swing_up") and widening["kept"]:
        return None if widening["after"] is None else float(widening["after"])
    return rec.predicted_cost


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


@dataclass
class _Search:
    """Outcome of one learned trial's policy search (the fields of its record)."""

    theta: np.ndarray
    start: str
    wall_s: float = 0.0
    iterations: int = 0
    message: str = ""
    compete_gap: float | None = None


class Learner:
    """One learning run of Algorithm 1 on a scenario's FMU plant, or its continuation from a checkpoint.

    Parameters
    ----------
    scenario : the learning problem
    settings : run settings (seed, number of trials, optimiser, dynamics model, native code, stall restarts,
        failure handling)
    out_dir : folder for trajectories, summary, policy and checkpoint (created; None writes nothing; the
        pictures of a run folder come from :func:`pilco_casadi.plotting.plot_run`). It is locked while the
        learner writes there (until :meth:`close`, which :meth:`run` calls at its end).
    log : text stream for progress lines (None for silence)
    resume : continue the run whose checkpoint is in ``out_dir`` from its last complete trial; the scenario,
        settings and FMU must equal the checkpoint's. Without a checkpoint the run starts afresh, in a folder
        holding no run files.
    overwrite : start a new run into a folder holding another run by moving the old run aside first (to
        ``<out_dir>.old-<time>``; see :func:`pilco_casadi.learning.runfolder.move_aside`); without it such a
        folder is refused. Not with ``resume``.

    Attributes
    ----------
    records, trajectories : the trials so far (random trials first)
    theta : (n_theta,) the current policy parameters; log_hyp : the last GP hyperparameters (None before)
    rng : the run's Generator; experience_s : seconds of plant interaction so far
    stop_reason : None while the run goes on, else why it stopped; resumed_from : trials read from a checkpoint
    saved_trials : trials in the last checkpoint written or read
    n_learned, n_total : the planned learned trials and all planned trials

    Raises
    ------
    InvalidArgumentError
        On invalid arguments or settings, ``resume`` without ``out_dir``, or a checkpoint written for another
        scenario or other settings (listing the differences).
    RunFolderError
        When ``out_dir`` is a file or cannot be written, is in use by another process (naming it), holds
        another run (without ``overwrite``), holds run files but no checkpoint to resume, or the FMU changed
        since the checkpoint of the run resumed.
    pilco_casadi.errors.PlantError
        When the FMU cannot be opened or its start state cannot be set (before any file is touched).
    """

    def __init__(self, scenario: Scenario, settings: LearnSettings | None = None, out_dir: str | Path | None = None,
                 *, log: TextIO | None = sys.stdout, resume: bool = False, overwrite: bool = False) -> None:
        if not isinstance(scenario, Scenario):
            raise InvalidArgumentError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
        settings = LearnSettings() if settings is None else settings
        if not isinstance(settings, LearnSettings):
            raise InvalidArgumentError(f"settings: expected a LearnSettings, got {type(settings).__name__}")
        settings.validate()
        for name, flag in (("resume", resume), ("overwrite", overwrite)):
            if not isinstance(flag, bool):
                raise InvalidArgumentError(f"{name}: expected True or False, got {flag!r}")
        if resume and overwrite:
            raise InvalidArgumentError("overwrite: expected False with resume=True (a resumed run continues the run "
                                       "in its folder; overwrite starts a new one)")
        self.scenario, self.settings, self.log = scenario, settings, log
        self.out = _runfolder.check_run_folder(out_dir) if out_dir is not None else None
        if resume and self.out is None:
            raise InvalidArgumentError("resume: expected out_dir, the run folder holding checkpoint.json, got None")
        if self.out is not None:  # the run's JSON files are strict: refuse NaN and inf before anything is written
            json_text(scenario.to_dict(), "scenario")
            json_text(settings.to_dict(), "settings")
        if self._enforces_constraints(scenario, settings):  # before any trial: no policy moves p(x_0)
            _constraints.check_start(scenario.constraints, scenario.state, scenario.mu0, scenario.S0)
        if settings.starts.n > 1 and self._enforces_constraints(scenario, settings):  # GP-MPC: settings.validate
            raise InvalidArgumentError(f"starts.n: expected 1 with chance constraints held (several starts are for "
                                       f"the unconstrained policy search), got {settings.starts.n}")
        self.n_learned = scenario.trials if settings.trials is None else int(settings.trials)
        self.n_total = scenario.random_trials + self.n_learned
        self.records: list[TrialRecord] = []
        self.trajectories: list[Any] = []
        self.experience_s = 0.0
        self.log_hyp: np.ndarray | None = None
        self.inducing: np.ndarray | None = None  # of the last model, when it was FITC (SparseGPSettings.warm_inducing)
        self.stop_reason: str | None = None
        self.resumed_from: int | None = None
        self.policy_fn: ca.Function | None = None
        self._wall_before = 0.0  # wall time of the earlier calls that ran this run's trials
        self._t_start = time.perf_counter()
        self._plant: Any = None
        self.saved_trials = 0
        self._lock = FolderLock(self.out) if self.out is not None else None
        self._manifest: Manifest | None = None
        self._pending: dict[str, Callable[[Path], StagedFile]] = {}  # the trial's files, written with its checkpoint
        try:
            plant = self.plant  # the FMU can be read and its start state set: checked before any file is touched
            self._plant_id = None if self.out is None else _runfolder.plant_identity(self.scenario.fmu, plant.path)
            if self.out is None:
                self._start(resume)
            else:
                self._open_folder(resume, overwrite)
        except BaseException:
            self.close()
            raise

    # -- set-up ------------------------------------------------------------------------------------------
    @staticmethod
    def _enforces_constraints(scenario: Scenario, settings: LearnSettings) -> bool:
        return bool(scenario.constraints) and (settings.search.constraints == "enforce"
                                               or settings.controller == "mpc")

    def say(self, text: str) -> None:
        """One progress line to the log stream."""
        if self.log is not None:
            print(text, file=self.log, flush=True)

    def _open_folder(self, resume: bool, overwrite: bool) -> None:
        """Lock the run folder, then restore its checkpoint (``resume``) or make sure it holds no other run
        (moving one aside with ``overwrite``); a folder this call created is removed again on failure."""
        out, lock, name = self.out, self._lock, self.scenario.name
        assert out is not None and lock is not None  # called with a run folder
        created = not out.exists()
        lock.acquire()
        try:
            if lock.stale is not None:
                self.say(f"[{name}] took over the lock of {out} left by process {lock.stale.get('pid')} "
                         f"(started {lock.stale.get('started')}), which ended without releasing it")
            _checkpoint.remove_temporary_files(out)  # left by a write that a kill interrupted
            if resume and _checkpoint.has_checkpoint(out):
                self._restore(_checkpoint.read_checkpoint(out))
                return
            found = _runfolder.run_files(out)
            if found and resume:
                raise RunFolderError(
                    f"{out}: holds run files ({', '.join(found[:3])}{', ...' if len(found) > 3 else ''}) but no "
                    f"checkpoint.json to resume from; start a new run with overwrite=True (`--overwrite`), which "
                    f"moves them aside")
            if found and not overwrite:
                raise RunFolderError(
                    f"{out}: holds another run ({', '.join(found[:3])}{', ...' if len(found) > 3 else ''}); "
                    f"continue it with resume=True (`pilco-casadi learn --resume {out}`) or start a new run "
                    f"there with overwrite=True (`--overwrite`), which moves the old one to {out.name}.old-<time>")
            if found:
                self.say(f"[{name}] moved the earlier run in {out} to {_runfolder.move_aside(out)} (overwrite)")
            self._manifest = Manifest(out)
            self._start(resume)
        except BaseException:
            lock.release()
            if created:  # leave nothing behind: the folder held only the lock
                (out / LOCK_FILE).unlink(missing_ok=True)
                try:
                    out.rmdir()
                except OSError:
                    pass
            raise

    def _start(self, resume: bool) -> None:
        if self.out is not None and resume:
            self.say(f"[{self.scenario.name}] no checkpoint in {self.out}: starting the run afresh")
        self.rng = np.random.default_rng(self.settings.seed)
        self.theta = _initial_policy(self.scenario, self.rng)

    def _restore(self, ck: _checkpoint.Checkpoint) -> None:
        assert self.out is not None
        _checkpoint.check_compatible(_checkpoint.with_current_defaults(ck), self.scenario.to_dict(),
                                     self.settings.to_dict())
        changed = _runfolder.plant_change(ck.plant, self._plant_id, self.plant.path)
        if changed:
            raise RunFolderError(f"{changed}; resume with the FMU the run was learned on, or start a new run")
        manifest = Manifest.read(self.out)
        if manifest is None:  # a run folder of a version before manifests: its files are recorded as they are
            manifest = Manifest(self.out)
            manifest.adopt(_runfolder.run_files(self.out))
        self._manifest = manifest
        self.saved_trials = ck.complete_trials
        self.records = [TrialRecord.from_dict(r) for r in ck.records]
        self._check_horizons()
        self.trajectories = list(ck.trajectories)
        self.theta, self.log_hyp, self.inducing = ck.theta, ck.log_hyp, ck.inducing
        self.rng = _checkpoint.generator_from_state(ck.rng_state)
        self.experience_s, self.stop_reason = ck.experience_s, ck.stop_reason
        self.resumed_from = ck.complete_trials
        self._wall_before = _checkpoint.wall_before(ck, self.out)
        self.say(f"[{self.scenario.name}] resuming {self.out} after {ck.complete_trials} complete trial(s) of "
                 f"{self.n_total}" + (f"; the run had stopped: {self.stop_reason}" if self.stop_reason else ""))

    def _check_horizons(self) -> None:
        """Refuse a checkpoint whose learned trials' horizons are not those the scenario's curriculum gives
        after the records before them (a run learned under another rule would continue differently)."""
        end_costs: list[float | None] = []
        for r in (r for r in self.records if r.kind == "learned"):
            expected = self.scenario.horizon_steps(end_costs)
            if r.horizon_steps is not None and r.horizon_steps != expected:  # None: GP-MPC, records before it
                raise InvalidArgumentError(
                    f"checkpoint: trial {r.index} predicted {r.horizon_steps} steps, but the scenario's horizon "
                    f"curriculum gives {expected} after the trials before it; resume with the code the run was "
                    f"learned with, or start a new run")
            end_costs.append(r.predicted_end_cost)

    # -- the run -------------------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Whether the run has stopped or ran all its planned trials."""
        return self.stop_reason is not None or len(self.records) >= self.n_total

    def run(self) -> LearningResult:
        """Run the remaining trials, write the final policy and summary, and return the result."""
        sc = self.scenario
        self.say(f"[{sc.name}] {sc.random_trials} random trial(s), then {self.n_learned} learned; "
                 f"dt = {sc.dt} s, T = {sc.steps} steps, {sc.policy} policy"
                 + (f" ({sc.centres} centres)" if sc.policy == "rbf" else "") + f", seed {self.settings.seed}"
                 + (f"; the policy search predicts from N(mu0, {sc.start_spread:g} S0)" if sc.start_spread != 1.0
                    else "")
                 + (f"; from N(mu0, {sc.solved_start_spread:g} S0) once {self._widening_rule()}"
                    + (f" (searched again from N(mu0, {sc.start_spread:g} S0) where that drops the swing-up by more "
                       f"than {sc.solved_spread_keep:g} of the horizon)" if sc.solved_spread_keep is not None else "")
                    + (f"; before that, a swing-up found from N(mu0, {sc.start_spread:g} S0) is searched again from "
                       f"N(mu0, {sc.solved_start_spread:g} S0) within its trial" if sc.widen_swing_up else "")
                    if sc.solved_start_spread is not None and self.settings.controller == "policy" else "")
                 + (f"; the horizon grows from {sc.horizon_start_s:g} s" if sc.horizon_start_s is not None
                    and self.settings.controller == "policy" else ""))
        try:
            while not self.done:
                if len(self.records) < sc.random_trials:
                    self.random_trial()
                else:
                    self.learned_trial()
            return self._finish()
        finally:  # an interrupt (KeyboardInterrupt) too: the checkpoint of the last complete trial stays
            self._pending.clear()
            self.close()

    def random_trial(self) -> TrialRecord:
        """Run the next trial with uniformly random actions; record and save it."""
        tr, wall = self._rollout(_random_actions(self.scenario, self.rng))
        rec = self._record(tr, "random", wall, predicted_cost=None)
        self._after_trial(rec)
        return rec

    def learned_trial(self) -> TrialRecord | None:
        """Train the GP on all data, search the policy, run it on the plant; record and save the trial.

        Returns None (and sets ``stop_reason``) when fewer than two transitions were recorded so far.
        """
        k = len(self.records)
        if sum(t.n_steps for t in self.trajectories) < 2:
            self.stop_reason = (f"trial {k}: fewer than 2 recorded transitions to train the GP on "
                                f"(every trial so far failed early)")
            self.say(f"  stopping: {self.stop_reason}")
            return None
        b = exploration_weight(k - self.scenario.random_trials, self.n_learned, self.scenario.b0)
        X, Y = training_data(self.scenario, self.trajectories)
        t0 = time.perf_counter()
        gp = fit_dynamics_model(X, Y, self.log_hyp, self.settings.model, trial=k, say=self.say, inducing=self.inducing)
        self.log_hyp = gp.log_hyp_
        self.inducing = np.array(gp.inducing_) if isinstance(gp, SparseGPModel) else None
        gp_wall = time.perf_counter() - t0
        self.say(f"  GP: n = {X.shape[0]}, trained in {gp_wall:.1f} s")
        if self.settings.controller == "mpc":
            return self._mpc_trial(gp, gp_wall)
        steps = self.horizon_steps()
        if steps < self.scenario.steps:
            self.say(f"  horizon: {steps} of {self.scenario.steps} steps ({steps * self.scenario.dt:g} s; "
                     f"curriculum)")
        problem, search, spread, widening = self._search_policy(gp, steps, b)
        self.theta = search.theta
        pred = problem.predict(self.theta)
        outside_p = None
        if self.scenario.constraints:
            outside = _constraints.predicted_violation(self.scenario.constraints, self.scenario.state, pred["M"],
                                                       pred["S"])
            outside_p = float(np.max(outside[:, 1:]))
        self.policy_fn = _horizon.controller_function(problem.structure, self.theta, self.scenario.u_max)
        handover = self._handover(gp)
        tr, wall = self._rollout(self._as_callable(self.policy_fn), steps)
        if isinstance(handover, _handover.Handover):
            handover_info: dict[str, Any] | None = {**handover.summary(), "steps": _handover.handover_steps(
                handover, self.scenario, tr.observed)}
        else:
            handover_info = None if handover is None else {"used": False, "reason": handover}
        lost = pred["lost_step"]
        lost_s = None if lost is None else round(lost * self.scenario.dt, 10)
        rec = self._record(tr, "learned", wall, predicted_cost=_finite_or_none(pred["J"]),
                           exploration_b=_finite_or_none(b),
                           gp_wall_s=gp_wall, predicted_lost_s=lost_s,
                           search_wall_s=search.wall_s, search_iterations=search.iterations,
                           search_message=search.message, search_start=search.start, predicted_outside_p=outside_p,
                           handover=handover_info, horizon_steps=steps,
                           predicted_end_cost=_finite_or_none(pred["cost_mean"][-1]), compete_gap=search.compete_gap,
                           search_spread=spread, widening=widening)
        self._save_learned_files(rec, pred, gp)
        if rec.whole_horizon(self.scenario.steps):  # a shorter trial's policy was searched for its start alone
            self._evaluate(rec)
        if self.settings.stop_when_solved:
            self.stop_reason = self._stop_when_solved(rec)
        self._after_trial(rec)
        return rec

    def horizon_steps(self) -> int:
        """The horizon (steps) of the next learned trial: the scenario's ``steps``, or fewer under its horizon
        curriculum (:meth:`~pilco_casadi.learning.scenarios.Scenario.horizon_steps`), from the records so far."""
        return self.scenario.horizon_steps([r.predicted_end_cost for r in self.records if r.kind == "learned"])

    def _handover(self, gp: Any) -> _handover.Handover | str | None:
        """With ``settings.handover.mode = "lqr"``, make ``policy_fn`` the hybrid of the searched policy and the LQR
        hand-over on the trial's model; returns the hand-over, why there is none (str), or None when off."""
        assert self.policy_fn is not None
        self.policy_fn, handover = _handover.executed_policy(self.policy_fn, self.scenario, gp, self.settings.handover)
        if isinstance(handover, str):
            self.say(f"  hand-over: none in this trial, {handover}")
        elif handover is not None:
            self.say(f"  hand-over: LQR gain {np.array2string(handover.K.ravel(), precision=3)} inside "
                     f"dx'P dx <= {handover.level:.3g}")
        return handover

    def _search_policy(self, gp: Any, steps: int,
                       b: float) -> tuple[ValueProblem, _Search, float, dict[str, Any] | None]:
        """The policy search of a learned trial on the model ``gp`` over ``steps``: from the wider start once an
        earlier learned trial started it (``Scenario.solved_start_spread``), and made again from the scenario's
        start where that drops the swing-up (``Scenario.solved_spread_keep``); before that, a swing-up found from the
        scenario's start is searched again from the wider one (``Scenario.widen_swing_up``). Returns the objective
        and the search of the policy to execute, the start spread k of that objective, and the record's
        ``widening``."""
        widened_by = widening_trial(self.scenario, self.records)
        spread = self.scenario.search_spread(widened_by is not None)
        if spread != self.scenario.start_spread and widened_by is not None:
            self.say(f"  search start: N(mu0, {spread:g} S0), {self._widened_by(widened_by)}")
        problem = value_problem(self.scenario, gp, self.settings.compile, steps, spread)
        search = self._search(problem, b, self._constraint_search(problem))
        if widened_by is None and self.scenario.widen_swing_up:
            return self._widen_swing_up(gp, problem, search, b)
        if spread == self.scenario.start_spread or self.scenario.solved_spread_keep is None:
            return problem, search, spread, None
        problem, search, widening = self._keep_swing_up(gp, problem, spread, search, b)
        return problem, search, spread if widening["kept"] else self.scenario.start_spread, widening

    def _keep_swing_up(self, gp: Any, problem: ValueProblem, spread: float, search: _Search,
                       b: float) -> tuple[ValueProblem, _Search, dict[str, Any]]:
        """With ``Scenario.solved_spread_keep``, after the policy search from the wider start N(mu0, ``spread`` S0):
        the predicted costs from the scenario's start of the policy it started from and of the one it found; when
        the rise drops the swing-up (:meth:`~pilco_casadi.learning.scenarios.Scenario.keeps_swing_up`), the search
        is made again from the scenario's start, and that one is executed. Returns the objective and the search
        of the trial's policy, and its record's ``widening``."""
        sc, steps = self.scenario, problem.structure.T
        nominal = value_problem(sc, gp, self.settings.compile, steps, sc.start_spread)
        before, after = nominal.predict(np.asarray(self.theta, dtype=float))["J"], nominal.predict(search.theta)["J"]
        widening: dict[str, Any] = {"before": _finite_or_none(before), "after": _finite_or_none(after),
                                    "kept": sc.keeps_swing_up(before, after, steps)}
        if widening["kept"]:
            return problem, search, widening
        assert sc.solved_spread_keep is not None  # keeps_swing_up is True without it
        self.say(f"  the search from N(mu0, {spread:g} S0) dropped the swing-up: from N(mu0, {sc.start_spread:g} S0) "
                 f"its policy is predicted at {after:.2f} against {before:.2f} for the policy it started from (a rise "
                 f"above {sc.solved_spread_keep:g} x {steps} steps); the search is made again from there")
        again = self._search(nominal, b, self._constraint_search(nominal))
        return nominal, _Search(again.theta, again.start, search.wall_s + again.wall_s,
                                search.iterations + again.iterations, again.message, again.compete_gap), widening

    def _widen_swing_up(self, gp: Any, problem: ValueProblem, search: _Search,
                        b: float) -> tuple[ValueProblem, _Search, float, dict[str, Any] | None]:
        """With ``Scenario.widen_swing_up``, after the policy search from the scenario's start (``problem``): when its
        policy is a swing-up (:meth:`~pilco_casadi.learning.scenarios.Scenario.swings_up`), one more search from the
        wider start of ``solved_start_spread``, starting from that policy, executed unless it drops the swing-up
        (:meth:`~pilco_casadi.learning.scenarios.Scenario.keeps_swing_up`, both judged from the scenario's start).
        Returns what :meth:`_search_policy` does; the record's ``widening`` has ``"from_swing_up": True``."""
        sc, steps = self.scenario, problem.structure.T
        before = problem.predict(search.theta)["J"]
        if not sc.swings_up(before, steps):
            return problem, search, sc.start_spread, None
        assert sc.solved_start_spread is not None  # widen_swing_up needs it
        wide = value_problem(sc, gp, self.settings.compile, steps, sc.solved_start_spread)
        self.say(f"  the search found a swing-up, predicted at {before:.2f} from N(mu0, {sc.start_spread:g} S0) (at "
                 f"most {sc.solved_spread_cost:g} x {steps}); it is searched again from N(mu0, "
                 f"{sc.solved_start_spread:g} S0), starting there")
        try:
            res = minimise(lambda th: wide.objective(th, b), search.theta, self.settings.search,
                           constraints=self._constraint_search(wide))
        except NonFiniteObjectiveError as exc:
            self.say(f"  the search from N(mu0, {sc.solved_start_spread:g} S0) cannot start at the swing-up ({exc}); "
                     f"the swing-up is executed")
            return problem, search, sc.start_spread, None
        after = problem.predict(res.theta)["J"]
        widening: dict[str, Any] = {"before": _finite_or_none(before), "after": _finite_or_none(after),
                                    "kept": sc.keeps_swing_up(before, after, steps), "from_swing_up": True}
        wall, iterations = search.wall_s + res.wall_s, search.iterations + res.n_iter
        self.say(f"  policy search from N(mu0, {sc.solved_start_spread:g} S0): J {res.initial_value:.3f} -> "
                 f"{res.value:.3f} in {res.n_iter} iterations ({res.wall_s:.1f} s); from N(mu0, {sc.start_spread:g} "
                 f"S0) its policy is predicted at {after:.2f}: "
                 + ("executed" if widening["kept"] else "it dropped the swing-up, which is executed instead"))
        if not widening["kept"]:
            return problem, dataclasses.replace(search, wall_s=wall, iterations=iterations), sc.start_spread, widening
        message = f"{search.message}; then from N(mu0, {sc.solved_start_spread:g} S0): {res.message}"
        return wide, _Search(res.theta, search.start, wall, iterations, message, search.compete_gap), \
            sc.solved_start_spread, widening

    def _widening_rule(self) -> str:
        """What starts the wider search of ``Scenario.solved_start_spread`` in this run, in words."""
        sc = self.scenario
        rate = sc.solved_spread_rate
        if rate is None or self.settings.evaluation.rollouts == 0:
            rule = "a learned trial is solved"
        else:
            k = self.settings.evaluation.rollouts
            rule = (f"a learned policy solves at least {rate:g} of its {k} evaluation rollouts (a trial not evaluated: "
                    f"once it is solved)")
        if sc.solved_spread_cost is not None:
            rule += (f" and is predicted at most {sc.solved_spread_cost:g} x the horizon's steps from "
                     f"N(mu0, {sc.start_spread:g} S0)")
        return rule

    def _widened_by(self, rec: TrialRecord) -> str:
        """Why the wider search is on, after the learned trial ``rec`` that started it: its policy's evaluated
        success under ``solved_spread_rate``, or its being solved (the rule without a rate, or a trial not
        evaluated), and its predicted cost under ``solved_spread_cost``."""
        sc = self.scenario
        rate = sc.solved_spread_rate
        if rate is not None and rec.success_rate is not None:
            why = (f"trial {rec.index}'s policy having solved {rec.success_rate:.2f} of its evaluation rollouts "
                   f"(at least {rate:g})")
        else:
            why = f"trial {rec.index} having been solved"
        cost = _cost_from_start(sc, rec)
        if sc.solved_spread_cost is not None and cost is not None:
            why += f", predicted at {cost:.2f} (at most {sc.solved_spread_cost:g} x {rec.horizon(sc.steps)})"
        return why

    def _evaluate(self, rec: TrialRecord) -> None:
        """Judge the trial's executed policy over the fresh rollouts of ``settings.evaluation`` (not experience,
        a Generator of their own: the run's draws do not change); the rate goes into the record."""
        k = self.settings.evaluation.rollouts
        if k == 0 or rec.failed is not None or self.policy_fn is None:
            return
        t0 = time.perf_counter()
        try:
            ev = _evaluation.success_rate(self.scenario, self.policy_fn, _evaluation.evaluation_generator(
                self.settings.seed), k)
        except PlantError as exc:  # the trial stands; its policy is not judged
            self.say(f"  evaluation of trial {rec.index}'s policy failed on the plant: {exc}")
            return
        rec.success_rate, rec.evaluation_wall_s = ev.rate, time.perf_counter() - t0
        self.say(f"  evaluation: {ev.n_solved} of {k} fresh rollouts solved (success {ev.rate:.2f}"
                 f"{', robust' if _evaluation.is_robust(ev.rate) else ''}) in {rec.evaluation_wall_s:.1f} s")

    def _stop_when_solved(self, rec: TrialRecord) -> str | None:
        """Why the run stops after this trial with ``stop_when_solved`` (None: it goes on): its policy solved at
        least ``stop_rate`` of its evaluation rollouts (is robust, by default) when the run evaluates its
        policies, else the trial was solved."""
        if self.settings.evaluation.rollouts > 0:
            rate, stop = rec.success_rate, self.settings.stop_rate
            if rate is None or rate < stop:
                return None
            what = "is robust" if stop == ROBUST_RATE else f"reached the stop rate {stop:g}"
            return (f"trial {rec.index}'s policy {what}: success {rate:.2f} over "
                    f"{self.settings.evaluation.rollouts} fresh rollouts (stop_when_solved)")
        return f"trial {rec.index} solved the task (stop_when_solved)" if rec.solved else None

    def _mpc_trial(self, gp: Any, gp_wall: float) -> TrialRecord:
        """A learned trial under GP-MPC on the trial's model: no policy search; the first solve is warm started
        with the previous trial's first H actions (zeros are a stationary point of a swing-up's plan)."""
        ctrl = MPCController(self.scenario, gp, self.settings.mpc, self.settings.compile)
        H = self.settings.mpc.horizon
        previous = np.zeros((H, self.scenario.U))
        last = self.trajectories[-1].actions[:H]
        previous[: last.shape[0]] = last
        ctrl.reset(previous.T)
        tr, wall = self._rollout(ctrl)
        info = ctrl.summary()
        rec = self._record(tr, "learned", wall, predicted_cost=None, gp_wall_s=gp_wall,
                           search_wall_s=float(sum(st.solve_s for st in ctrl.steps)),
                           search_iterations=int(sum(max(st.iterations, 0) for st in ctrl.steps)),
                           search_message=(f"{info['steps']} solves, median {info['solve_s_median']:.3g} s, "
                                           f"{info['fallbacks']} fallback(s); {', '.join(info['statuses'])}"),
                           mpc=info)
        self.say(f"  GP-MPC: {rec.search_message}")
        if self.out is not None:  # written with the trial's checkpoint, through the manifest
            controller = _runfolder.policy_bytes(ctrl.function())
            self._pending["mpc.casadi"] = lambda path: stage_bytes(path, controller)
        if self.settings.stop_when_solved and rec.solved:
            self.stop_reason = f"trial {rec.index} solved the task (stop_when_solved)"
        self._after_trial(rec)
        return rec

    # -- policy search -------------------------------------------------------------------------------------
    def _constraint_search(self, problem: ValueProblem) -> Constraints | None:
        """The chance constraints of the trained model for the search, or None when they are not enforced."""
        if not self._enforces_constraints(self.scenario, self.settings):
            return None
        cp = _constraints.constraint_problem(self.scenario.constraints, self.scenario.state, problem.structure,
                                             problem.fixed, self.settings.compile)
        return Constraints(cp.size, cp.values, cp.jacobian)

    def _search(self, problem: ValueProblem, b: float, constraints: Constraints | None = None) -> _Search:
        """The policy search of one learned trial, from the current policy or a fresh one (see
        :data:`SEARCH_STARTS`); a non-finite objective at the start is a numerical fact about that point, so
        the search starts once more from a fresh initial policy, and keeps the current one if that fails too.
        With several starts (``settings.starts.n > 1``) the searches of :mod:`~pilco_casadi.learning.multistart`
        run instead, start 0 being the start of the one search; so do they on a stall with ``stall.mode =
        "compete"``, the current policy being one more start."""
        def fun(th: np.ndarray) -> tuple[float, np.ndarray]:
            return problem.objective(th, b)

        def progress(n_eval: int, v: float, best: float) -> None:
            if n_eval % 10 == 0:
                self.say(f"    policy search: {n_eval:4d} evaluations, J = {v:9.4f}, best {best:9.4f}")

        start, kind = self.theta, "previous"
        stall = _stall(self.records, self.settings, problem.structure.T, self.scenario.steps)
        compete = bool(stall) and self.settings.stall.mode == "compete" and constraints is None
        limit = self.settings.stall.compete_limit
        if compete and _limit_restarts(self.records, self.settings, self.scenario.steps):
            compete = False
            stall = (f"{stall}, and the current policy won the last {limit} competing search" + "es" * (limit > 1)
                     + f" by less than {self.settings.stall.compete_close:.0%} of the fresh objective")
        if stall:
            start, kind = _initial_policy(self.scenario, self.rng), "stall"
            self.say(f"  stall: {stall}; the policy search starts from a fresh initial policy"
                     + (", and from the current one, kept only if its objective ends more than "
                        f"{self.settings.stall.tolerance:g} lower" if compete else ""))
        if self.settings.starts.n > 1 or compete:
            starts = _multistart.draw_starts(self.theta, _multistart.Start(kind, start), self.settings.starts,
                                             self.rng, lambda rng: _initial_policy(self.scenario, rng))
            if compete:  # the current policy as the last start (nothing more is drawn)
                starts.append(_multistart.Start("previous", np.array(self.theta, dtype=float)))
            multi = _multistart.search_from_starts(problem, b, starts, self.settings.search, self.settings.compile,
                                                   self.settings.client, self.theta,
                                                   self.settings.stall.tolerance if compete else None)
            self.say(f"  policy search, {len(starts)} starts in {multi.wall_s:.1f} s: {multi.message}")
            gap = _multistart.compete_gap(starts, multi) if compete else None
            return _Search(multi.theta, multi.kind, multi.wall_s, multi.iterations, multi.message, gap)
        try:
            res = minimise(fun, start, self.settings.search, callback=progress, constraints=constraints)
        except NonFiniteObjectiveError as exc:
            # not finite at the start (e.g. the new model predicts NaN there): start once from a fresh initial
            # policy; if that fails too, keep the policy and gather more data (the restarted search has the
            # whole time cap of a search again)
            self.say(f"  policy search cannot start at the current policy ({exc}); trying a fresh initial policy")
            try:
                res = minimise(fun, _initial_policy(self.scenario, self.rng), self.settings.search, callback=progress,
                               constraints=constraints)
                kind = "fresh"
            except NonFiniteObjectiveError as exc2:
                message = f"skipped, the current policy is kept: {exc}; a fresh initial policy failed too: {exc2}"
                self.say(f"  policy search {message}")
                return _Search(self.theta, "kept", message=message)
        self.say(f"  policy search: J {res.initial_value:.3f} -> {res.value:.3f} in {res.n_iter} iterations "
                 f"({res.n_eval} evaluations, {res.wall_s:.1f} s): {res.message}")
        return _Search(res.theta, kind, res.wall_s, res.n_iter, res.message)

    # -- plant trials and records --------------------------------------------------------------------------
    @property
    def plant(self) -> Any:
        """The scenario's plant, opened on first use (refused when its start state cannot be set, since every
        trial starts from a sampled state) and closed by :meth:`close`. Under GP-MPC the trial's wall-time
        limit grows by the solves' caps (``steps * (mpc.max_time_s + 1)``): they run inside the trial."""
        if self._plant is None:
            ps = self.settings.plant
            trial_timeout = ps.trial_timeout_s
            if trial_timeout is not None and self.settings.controller == "mpc":  # the solves run inside the trial
                trial_timeout += self.scenario.steps * (self.settings.mpc.max_time_s + 1.0)
            plant = open_plant(self.scenario, step_timeout_s=ps.step_timeout_s, trial_timeout_s=trial_timeout,
                               isolation=ps.isolation)
            try:
                plant.require_settable_state()
            except BaseException:
                plant.close()
                raise
            self._plant = plant
        return self._plant

    def close(self) -> None:
        """Close the plant and unlock the run folder (idempotent); the run can go on later: the next trial
        reopens the plant and locks the folder again, refusing if another process changed its files."""
        try:
            self._close_plant()
        finally:
            if self._lock is not None:
                self._lock.release()

    def _close_plant(self) -> None:
        plant, self._plant = self._plant, None
        if plant is not None:
            plant.close()

    def __enter__(self) -> Learner:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @staticmethod
    def _as_callable(fn: ca.Function) -> Callable[[np.ndarray], np.ndarray]:
        def policy(x: np.ndarray) -> np.ndarray:
            return np.asarray(fn(x)).ravel()

        return policy

    def _rollout(self, policy: Any, steps: int | None = None) -> tuple[Any, float]:
        """One trial of ``steps`` steps (None: the scenario's) on the plant; a plant that hangs
        (:class:`~pilco_casadi.errors.PlantTimeoutError`) gives the trial up to its last step, marked failed, and
        stops the run: its FMU cannot be trusted any more."""
        t0 = time.perf_counter()
        x0 = self.rng.multivariate_normal(self.scenario.mu0, self.scenario.S0)
        try:
            tr = self.plant.rollout(policy, x0, self.scenario.steps if steps is None else steps,
                                    noise_std=self.scenario.noise_std, rng=self.rng)
        except PlantTimeoutError as exc:
            partial = getattr(exc, "trajectory", None)
            if partial is None:  # it hung before the first step (in its reset): there is no trial to record
                self._close_plant()
                raise
            tr = dataclasses.replace(partial, failed=f"the plant hung: {exc}")
            self.stop_reason = f"trial {len(self.records)}: the plant hung ({exc})"
            self._close_plant()
        return tr, time.perf_counter() - t0

    def _record(self, tr: Any, kind: str, wall: float, **fields: Any) -> TrialRecord:
        self.experience_s += tr.duration
        costs = tr.costs
        if self.scenario.constraints:
            fields["steps_outside"] = _constraints.actual_violations(self.scenario.constraints, self.scenario.state,
                                                                     tr.states)
        rec = TrialRecord(index=len(self.records), kind=kind, steps=tr.n_steps,
                          experience_s=round(self.experience_s, 10), actual_cost=float(np.sum(costs[1:])),
                          solved=is_solved(self.scenario, tr.times, costs), trial_wall_s=wall, failed=tr.failed,
                          **fields)
        self.records.append(rec)
        self.trajectories.append(tr)
        if self.out is not None:
            self._pending[f"trial_{rec.index:02d}.npz"] = lambda path: stage_file(
                path, tr.save, _checkpoint.trajectory_file_check(tr))
        status = "SOLVED" if rec.solved else "not solved"
        pred = "" if rec.predicted_cost is None else f"predicted {rec.predicted_cost:7.3f}, "
        if rec.predicted_lost_s is not None:
            pred += f"model loses track of the angles at {rec.predicted_lost_s:.2f} s, "
        if rec.predicted_outside_p is not None:
            pred += f"predicted P(outside) <= {rec.predicted_outside_p:.3f}, "
        if rec.steps_outside is not None:
            pred += f"{rec.steps_outside} step(s) outside the bounds, "
        self.say(f"  trial {rec.index:2d} ({kind}): {pred}actual cost {rec.actual_cost:7.3f}, "
                 f"experience {rec.experience_s:6.1f} s, {status}" + (f", FAILED: {rec.failed}" if rec.failed else ""))
        return rec

    def _after_trial(self, rec: TrialRecord) -> None:
        if self.stop_reason is not None and rec.failed and rec.failed.startswith("the plant hung"):
            self.say(f"  stopping: {self.stop_reason}")
        elif rec.failed and self.settings.on_plant_failure == "stop":
            self.stop_reason = f"trial {rec.index} failed on the plant (on_plant_failure = 'stop'): {rec.failed}"
            self.say(f"  stopping: {self.stop_reason}")
        self._write_summary()
        self._save_checkpoint()

    # -- files -------------------------------------------------------------------------------------------
    def _save_learned_files(self, rec: TrialRecord, pred: dict[str, Any], gp: Any) -> None:
        if self.out is None:
            return
        policy_fn, log_hyp = self.policy_fn, self.log_hyp
        assert policy_fn is not None and log_hyp is not None  # a learned trial follows a model fit and a search
        inducing = {"inducing": np.asarray(gp.inducing_)} if isinstance(gp, SparseGPModel) else {}
        policy = _runfolder.policy_bytes(policy_fn)
        prediction = npz_bytes(dict(M=pred["M"], S=stacked_blocks(pred["S"]), cost_mean=pred["cost_mean"],
                                    cost_var=pred["cost_var"], theta=self.theta, log_hyp=log_hyp, **inducing))
        self._pending["policy.casadi"] = lambda path: stage_bytes(path, policy)
        self._pending[f"prediction_{rec.index:02d}.npz"] = lambda path: stage_bytes(path, prediction)

    def wall_s(self) -> float:
        """Wall time of the run so far: the earlier calls' and this call's (when it ran a trial)."""
        ran_trials = len(self.records) > (self.resumed_from or 0)
        return self._wall_before + (time.perf_counter() - self._t_start if ran_trials else 0.0)

    def _save_checkpoint(self) -> None:
        if self.out is None:
            return
        self._flush(_checkpoint.Checkpoint(
            scenario=self.scenario.to_dict(), settings=self.settings.to_dict(),
            records=[asdict(r) for r in self.records], trajectories=self.trajectories, theta=self.theta,
            log_hyp=self.log_hyp, rng_state=_checkpoint.generator_state(self.rng), experience_s=self.experience_s,
            stop_reason=self.stop_reason, extra={"wall_s": self.wall_s()}, plant=self._plant_id, inducing=self.inducing,
        ))

    def _flush(self, checkpoint: _checkpoint.Checkpoint | None = None) -> None:
        """Write the pending files (verified), with the checkpoint when given, in one commit of the manifest."""
        pending, self._pending = self._pending, {}
        out, manifest = self.out, self._relock()
        assert out is not None  # files are pending only with a run folder
        staged: list[StagedFile] = []
        try:
            for name, stage in pending.items():
                staged.append(stage(out / name))
        except BaseException:
            for f in staged:
                f.discard()
            raise
        if checkpoint is None:
            manifest.commit(staged)
        else:
            _checkpoint.write_checkpoint(out, checkpoint, files=staged, manifest=manifest)
            self.saved_trials = checkpoint.complete_trials

    def _relock(self) -> Manifest:
        """The manifest, with the folder locked again after :meth:`close` (refused when another process
        changed the folder's files meanwhile)."""
        lock, manifest = self._lock, self._manifest
        assert lock is not None and manifest is not None  # set up with the run folder
        if not lock.held:
            lock.acquire()
            on_disk = Manifest.read(manifest.folder)
            if (on_disk.files if on_disk is not None else {}) != manifest.files:
                lock.release()
                raise RunFolderError(f"{manifest.folder}: its files were changed by another process since this "
                                     f"learner closed it; resume the run with a new learner")
        return manifest

    def summary(self) -> dict[str, Any]:
        """The run's ``summary.json`` contents."""
        solved = [r for r in self.records if r.solved]
        robust = _first_robust(self.records)
        judged = [r for r in self.records if r.success_rate is not None]
        return {
            "format": "pilco-casadi.summary/1",
            "scenario": self.scenario.name,
            "state_names": list(self.scenario.state),
            "action_names": list(self.scenario.action),
            "seed": self.settings.seed,
            "solved": bool(solved),
            "experience_to_solve_s": solved[0].experience_s if solved else None,
            "evaluation_rollouts": self.settings.evaluation.rollouts,
            "robust": robust is not None,
            "experience_to_robust_s": None if robust is None else robust.experience_s,
            # the rate that made the policy robust, else that of the last policy judged (None: none was)
            "success_rate": (robust or judged[-1]).success_rate if judged else None,
            # that of the last policy judged: the run's final policy when its last trial was judged (with a stop
            # rate above the robust one, the rate it stopped at)
            "final_success_rate": judged[-1].success_rate if judged else None,
            "wall_s": self.wall_s(),
            "stop_reason": self.stop_reason,
            "resumed_from": self.resumed_from,
            "trials": [asdict(r) for r in self.records],
        }

    def _write_summary(self) -> None:
        """Make the summary pending (strict JSON, refused here when a required number is not finite)."""
        if self.out is not None:
            text = json_text(self.summary(), str(self.out / "summary.json"), indent=2).encode()
            self._pending["summary.json"] = lambda path: stage_bytes(path, text)

    def _saved_hybrid(self) -> ca.Function | None:
        """The run's saved ``policy.casadi`` when the run hands over to an LQR gain (a hybrid policy cannot be
        rebuilt from ``theta`` alone: its gain comes from the last trial's model), verified; else None."""
        if self.out is None or self.settings.handover.mode == "off" or not (self.out / "policy.casadi").is_file():
            return None
        path = self.out / "policy.casadi"
        return _runfolder.policy_from_bytes(read_verified(path, self._manifest), str(path))

    def _finish(self) -> LearningResult:
        saved = None
        if self.policy_fn is None:  # a resumed run that ran no learned trial in this call
            saved = self._saved_hybrid()
            self.policy_fn = saved if saved is not None else _horizon.controller_function(
                horizon_structure(self.scenario, 1), self.theta, self.scenario.u_max)
        policy_fn = self.policy_fn
        result = LearningResult(self.scenario, self.records, self.trajectories, self.theta, policy_fn, self.out,
                                self.wall_s(), self.stop_reason, self.resumed_from)
        if self.out is not None:
            if self.settings.controller == "policy" and saved is None:  # a GP-MPC run's controller is mpc.casadi
                policy = _runfolder.policy_bytes(policy_fn)
                self._pending["policy.casadi"] = lambda path: stage_bytes(path, policy)
            self._write_summary()
            self._flush()
        solved = result.experience_to_solve_s
        ran = len(self.records) > (self.resumed_from or 0)
        outcome = "not solved" if solved is None else f"solved after {solved:.1f} s of experience"
        if self.settings.evaluation.rollouts > 0:
            robust = result.experience_to_robust_s
            outcome += ("; no policy robust" if robust is None else
                        f"; robust (success >= {ROBUST_RATE:g} over {self.settings.evaluation.rollouts} fresh "
                        f"rollouts) after {robust:.1f} s")
            stop = self.settings.stop_rate
            if self.settings.stop_when_solved and stop != ROBUST_RATE and self.settings.controller == "policy":
                at = next((r for r in self.records if r.success_rate is not None and r.success_rate >= stop), None)
                outcome += (f"; no policy at the stop rate {stop:g}" if at is None else
                            f"; at the stop rate {stop:g} after {at.experience_s:.1f} s")
        self.say(f"[{self.scenario.name}] {outcome}; wall time {result.wall_s:.0f} s"
                 + ("" if self.resumed_from is None else f" ({time.perf_counter() - self._t_start:.0f} s in this call)"
                    if ran else " (recorded; this call ran no trial)"))
        return result


def learn(scenario: Scenario, settings: LearnSettings | None = None, out_dir: str | Path | None = None, *,
          log: TextIO | None = sys.stdout, resume: bool = False, overwrite: bool = False) -> LearningResult:
    """Run Algorithm 1 on the scenario's plant, or continue a run from its checkpoint: ``Learner(...).run()``.

    Parameters are those of :class:`Learner`.

    Returns
    -------
    LearningResult
        With ``resume=True``, the same trials, trajectories and policy as an uninterrupted run with the same
        seed (bit-identical on the same machine; see the module docstring for the time-cap caveat).

    Raises
    ------
    InvalidArgumentError, RunFolderError, PlantError
        As :class:`Learner`.
    KeyboardInterrupt
        On Ctrl-C; the checkpoint of the last complete trial stays (``resume=True`` continues from it).
    pilco_casadi.errors.CholeskyError
        When GP training fails even after jitter escalation, naming the matrix and its condition number (the
        checkpoint of the trials before is kept, so the experience is not lost).
    """
    return Learner(scenario, settings, out_dir, log=log, resume=resume, overwrite=overwrite).run()
