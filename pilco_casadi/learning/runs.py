"""Reading a run folder back: its checkpoint with the scenario and settings it was learned with, its policy,
and the dynamics model and objective of any of its learned trials, rebuilt exactly.

Every file is verified against the folder's ``manifest.json`` before it is parsed
(:func:`pilco_casadi._util.files.read_verified`): a file that differs from what the run wrote raises
:class:`~pilco_casadi.errors.IntegrityError` instead of loading (a corrupted ``policy.casadi`` can crash
CasADi's deserialiser, or load and act differently). A folder without a manifest (files put there by hand,
or a run of a version before manifests) is read unverified.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
import numpy.typing as npt

from pilco_casadi._util.files import Manifest, read_verified
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.gp import rebuild_dynamics_model
from pilco_casadi.learning import checkpoint as _checkpoint
from pilco_casadi.learning import handover as _handover
from pilco_casadi.learning.objective import ValueProblem, exploration_weight, training_data, value_problem
from pilco_casadi.learning.runfolder import policy_from_bytes
from pilco_casadi.learning.scenarios import Scenario
from pilco_casadi.learning.settings import LearnSettings
from pilco_casadi.moments import horizon as _horizon
from pilco_casadi.moments.horizon import controller_dims

__all__ = ["read_run", "load_policy", "TrialModel", "trial_model", "trial_policy", "WideningCosts", "widening_costs"]


def load_policy(path: str | Path) -> ca.Function:
    """Load a policy saved with ``casadi.Function.save`` (e.g. a run's ``policy.casadi``).

    Parameters
    ----------
    path : path-like, the ``.casadi`` file

    Returns
    -------
    casadi.Function ``x`` (Dx, 1) -> ``u`` (U, 1)

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    IntegrityError
        If the file's folder has a ``manifest.json`` and the file is not recorded there or differs from what
        was written (checked before CasADi reads a byte of it).
    InvalidArgumentError
        If the file is not a serialised Function, or the Function is not one column in, one column out.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: no policy file at {p}")
    fn = policy_from_bytes(read_verified(p), str(p))
    controller_dims(fn, "path")
    return fn


def read_run(out_dir: str | Path) -> tuple[_checkpoint.Checkpoint, Scenario, LearnSettings]:
    """The checkpoint of a run folder with the scenario and settings it was learned with, rebuilt.

    Parameters
    ----------
    out_dir : folder of a learning run (holding ``checkpoint.json``)

    Returns
    -------
    checkpoint, scenario, settings : the scenario and settings equal the checkpoint's (checked), so
        ``learn(scenario, settings, out_dir, resume=True)`` continues that run

    Raises
    ------
    ValueError
        On a damaged checkpoint (:class:`~pilco_casadi.errors.IntegrityError` when a file differs from the
        run's manifest) or one whose scenario or settings cannot be rebuilt.
    """
    ck = _checkpoint.read_checkpoint(out_dir)
    scenario, settings = Scenario.from_dict(ck.scenario), LearnSettings.from_dict(ck.settings)
    _checkpoint.check_compatible(_checkpoint.with_current_defaults(ck), scenario.to_dict(), settings.to_dict())
    return ck, scenario, settings


@dataclass
class TrialModel:
    """The dynamics model of one learned trial of a run and the policy-search objective on it.

    Attributes
    ----------
    trial : index K of the learned trial (random trials counted)
    n : number of training transitions (those of the trials before K)
    gp : the model (:class:`~pilco_casadi.gp.GPModel`, or the sparse model above 300 points)
    exact : True when ``gp`` is the run's model itself (its saved hyperparameters, and inducing inputs for
        the sparse model); False for a sparse model of a run that did not save its inducing inputs, which
        is trained again from the saved hyperparameters
    b : exploration weight (eq. 5) of the run's search at this trial
    theta : (n_theta,) policy parameters the run's search found at this trial, executed in trial K
    theta_before : (n_theta,) policy parameters the search started from (the previous trial's result;
        None for the first learned trial, which starts from the initial policy)
    problem : the objective on the model (structure, fixed inputs, value function), as the learner built it
    """

    trial: int
    n: int
    gp: Any
    exact: bool
    b: float
    theta: np.ndarray
    theta_before: np.ndarray | None
    problem: ValueProblem

    @property
    def structure(self) -> _horizon.Structure:
        """The horizon structure of the objective (GP data padded to the learner's size bucket)."""
        return self.problem.structure

    @property
    def fixed(self) -> dict[str, ca.DM]:
        """The fixed inputs of the value function (start distribution, bounds, cost, GP data)."""
        return self.problem.fixed

    @property
    def value(self) -> ca.Function:
        """The value function, of ``theta``, ``b`` and ``**fixed``, with outputs ``J`` and ``dJ``."""
        return self.problem.value

    def objective(self, theta: npt.ArrayLike, b: float | None = None) -> tuple[float, np.ndarray]:
        """Value of eq. 5 and its gradient at ``theta`` (n_theta,), with the trial's ``b`` unless given."""
        return self.problem.objective(np.asarray(theta, dtype=float), self.b if b is None else float(b))

    def predict(self, theta: npt.ArrayLike) -> dict[str, Any]:
        """The model's prediction of the horizon under the policy ``theta`` (n_theta,), as the learner
        computes it for its trials: ``M`` (T+1, E), ``S`` (T+1, E, E), ``cost_mean`` and ``cost_var``
        (T+1,), ``J``, the sum of the expected costs of steps 1..T (b = 0), and ``lost_step``
        (:func:`pilco_casadi.moments.horizon.lost_track_step`). ``prediction_KK.npz`` holds the same arrays,
        with ``S`` as the blocks side by side, (E, (T+1) E)."""
        return self.problem.predict(np.asarray(theta, dtype=float))


def trial_model(out_dir: str | Path, trial: int, say: Callable[[str], None] = lambda text: None) -> TrialModel:
    """The dynamics model a run trained for its learned trial ``trial``, and the objective on it.

    The model is conditioned on the transitions of the trials before ``trial`` with the hyperparameters
    (and, for the sparse model, the inducing inputs) the run saved for that trial in
    ``prediction_KK.npz``, so it predicts what the run's model predicted; a sparse model of a run written
    before the inducing inputs were saved is trained again from those hyperparameters
    (``TrialModel.exact`` is then False). The objective is the learner's (same horizon, that of the trial's
    record under a horizon curriculum, cost, start distribution, exploration weight and native-code settings).

    Parameters
    ----------
    out_dir : folder of a learning run (holding ``checkpoint.json`` and ``prediction_KK.npz``)
    trial : index K of a learned trial that the run completed
    say : receives warnings of the GP training (as the learner's log does)

    Raises
    ------
    ValueError
        When ``trial`` is not a completed learned trial of the run, or its prediction file is missing.
    IntegrityError
        When a file of the run differs from its entry in the run's manifest.
    """
    out = Path(out_dir)
    ck, scenario, settings = read_run(out)
    n_learned = scenario.trials if settings.trials is None else settings.trials
    K = int(trial)
    last = min(ck.complete_trials, scenario.random_trials + n_learned)
    if K != trial or not scenario.random_trials <= K < last:
        raise InvalidArgumentError(f"trial: expected a completed learned trial of {out}, in "
                                   f"[{scenario.random_trials}, {last}), got {trial!r}")
    path = out / f"prediction_{K:02d}.npz"
    if not path.is_file():
        raise InvalidArgumentError(f"trial: {path} is missing, so the model of trial {K} cannot be rebuilt")
    manifest = Manifest.read(out)
    with np.load(io.BytesIO(read_verified(path, manifest)), allow_pickle=False) as saved:
        theta, log_hyp = np.array(saved["theta"]), np.array(saved["log_hyp"])
        inducing = np.array(saved["inducing"]) if "inducing" in saved.files else None
    before = out / f"prediction_{K - 1:02d}.npz"
    theta_before = None
    if K > scenario.random_trials and before.is_file():
        with np.load(io.BytesIO(read_verified(before, manifest)), allow_pickle=False) as saved:
            theta_before = np.array(saved["theta"])
    X, Y = training_data(scenario, ck.trajectories[:K])
    gp, exact = rebuild_dynamics_model(X, Y, log_hyp, inducing, settings.model, trial=K, say=say)
    problem = value_problem(scenario, gp, settings.compile, ck.records[K].get("horizon_steps"),
                            ck.records[K].get("search_spread"))
    b = exploration_weight(K - scenario.random_trials, n_learned, scenario.b0)
    return TrialModel(trial=K, n=int(X.shape[0]), gp=gp, exact=exact, b=b, theta=theta, theta_before=theta_before,
                      problem=problem)


def trial_policy(out_dir: str | Path, trial: int) -> ca.Function:
    """The policy a run executed in its learned trial ``trial``, rebuilt from the run folder.

    The searched policy of ``prediction_KK.npz``, and, when the run handed over to an LQR gain near the goal
    (``LearnSettings.handover``), the hybrid with the hand-over designed on the trial's model
    (:func:`trial_model`), as the learner built it; for the run's last learned trial this is its
    ``policy.casadi``. A policy a run went on past (a run with a stop rate above the robust one, say) can so be
    judged again, over other rollouts. Where the trial's model cannot be rebuilt exactly (``TrialModel.exact``
    False: a sparse model of a run written before its inducing inputs were saved), the hand-over is designed on
    the model trained again, so its gain may differ a little from the one the run executed.

    Parameters
    ----------
    out_dir : folder of a learning run
    trial : index K of a learned trial that the run completed

    Returns
    -------
    casadi.Function ``x`` (Dx, 1) -> ``u`` (U, 1), the bounded policy

    Raises
    ------
    ValueError, IntegrityError
        As :func:`trial_model`.
    """
    _, scenario, settings = read_run(out_dir)
    model = trial_model(out_dir, trial)
    policy = _horizon.controller_function(model.problem.structure, model.theta, scenario.u_max)
    return _handover.executed_policy(policy, scenario, model.gp, settings.handover)[0]


class WideningCosts(NamedTuple):
    """What :func:`widening_costs` returns: the two predicted costs, and whether the trial's model was rebuilt
    exactly (``TrialModel.exact``; False for a sparse model of a run that did not save its inducing inputs, trained
    again, so the costs are close to the run's and not equal)."""

    before: float
    after: float
    exact: bool


def widening_costs(out_dir: str | Path, trial: int) -> WideningCosts:
    """The predicted costs from the scenario's start N(mu0, ``start_spread`` S0), on the model of the learned trial
    ``trial``, of the policy its search started from and of the policy it found: what
    ``Scenario.solved_spread_keep`` judges a search from the wider start by
    (:meth:`~pilco_casadi.learning.scenarios.Scenario.keeps_swing_up`). A run made without that setting is, up to
    the first trial whose search the setting would make again, the run made with it: so its trials say where the
    setting would change it. For a trial of a run with the setting, the costs are the ``before`` and ``after`` of
    its record's ``widening`` where the search was kept; where it was made again, the dropped policy was not saved,
    and this is refused.

    Parameters
    ----------
    out_dir : folder of a learning run
    trial : index K of a learned trial that the run completed, after the first learned one (which starts from the
        initial policy and never from the wider start)

    Returns
    -------
    WideningCosts
        ``before`` and ``after``, sums of the expected costs of the horizon's steps (that of the trial's record),
        and ``exact``

    Raises
    ------
    ValueError, IntegrityError
        As :func:`trial_model`; ValueError too for the first learned trial, for a trial whose wider search
        was made again, and for a trial that searched from the wider start from its own swing-up
        (``Scenario.widen_swing_up``).
    """
    ck, scenario, settings = read_run(out_dir)
    model = trial_model(out_dir, trial)
    if model.theta_before is None:
        raise InvalidArgumentError(f"trial: expected a learned trial after the first one of {out_dir} (whose search "
                                   f"started from the policy of a learned trial), got {trial!r}")
    if (ck.records[model.trial].get("widening") or {}).get("from_swing_up"):
        raise InvalidArgumentError(f"trial: trial {trial} of {out_dir} searched from the wider start from its own "
                                   f"swing-up (Scenario.widen_swing_up), not from the policy before it; its record's "
                                   f"widening holds the costs")
    if (ck.records[model.trial].get("widening") or {}).get("kept") is False:
        raise InvalidArgumentError(f"trial: trial {trial} of {out_dir} searched again from the scenario's start; the "
                                   f"policy of its wider search is not saved (its record's widening holds the costs)")
    nominal = value_problem(scenario, model.gp, settings.compile, model.structure.T, scenario.start_spread)
    return WideningCosts(nominal.predict(model.theta_before)["J"], nominal.predict(model.theta)["J"], model.exact)
