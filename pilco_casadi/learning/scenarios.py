"""Scenarios as data: a plant FMU, its variables, the start distribution, the cost and the learning settings.

The built-in scenarios carry the paper's settings (and those of the reference
implementation where the paper is silent). A user scenario is a :class:`Scenario` built in Python or read
from a TOML file with :func:`load_scenario`; every key is documented on the dataclass.

Example TOML file (a pendulum FMU of one's own)::

    name = "my-pendulum"
    fmu = "plants/pendulum.fmu"      # relative to the TOML file
    state = ["phi", "omega"]
    action = ["tau"]
    angles = [0]
    dt = 0.1
    duration_s = 4.0
    mu0 = [0.0, 0.0]
    S0 = [0.01, 0.01]                # a list is the diagonal; a list of lists the full matrix
    u_max = [2.5]
    gp_inputs = [1, 2, 3]            # indices into [state..., sin, cos of each angle]
    policy_inputs = [1, 2, 3]
    [cost]
    target = [3.141592653589793, 0.0, 0.0, -1.0]
    tip = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]   # tip - tip target = tip @ (xa - target)
    width = 0.5
    # kind = "quadratic"             # c = (xa - target)^T W (xa - target) instead of the saturating cost

Further optional keys: ``policy = "linear"`` (default ``"rbf"``), ``centres``, ``random_trials``, ``trials``,
``b0``, ``start_spread``, ``solved_start_spread``, ``solved_spread_rate``, ``solved_spread_cost``,
``solved_spread_keep``, ``widen_swing_up``, ``horizon_start_s``, ``horizon_step_s``, ``horizon_end_cost``,
``horizon_patience``, ``noise_std``, ``parameters``, ``state_parameters``, ``solved_cost``, ``solved_window_s``
(the fields of :class:`Scenario`), and chance constraints on states as ``[[constraints]]``
tables (format in :mod:`pilco_casadi.learning.constraints`)::

    [[constraints]]
    state = "x"
    lower = -0.5
    upper = 0.5
    delta = 0.05

and defaults of the learn command for the scenario, in the keys of ``--set`` (``Scenario.learn_defaults``)::

    [learn_defaults]
    starts.n = 2                     # two policy searches per learned trial unless --starts says otherwise

When ``fmu`` names a built-in model (``fmu = "pendulum"``), ``[cost]`` may give ``width`` alone: the tip
map and the upright target then come from the model's geometry with the scenario's ``parameters`` (a
``target`` given beside it replaces the upright one).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pilco_casadi._util.validation import (
    as_array,
    as_covariance,
    as_finite_float,
    as_index_list,
    as_matrix,
    as_non_negative_int,
    as_positive_float,
    as_positive_int,
    as_vector,
    is_real_number,
)
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.constraints import StateConstraint, constraint_sides
from pilco_casadi.models import MODELS, get_model
from pilco_casadi.moments import costs as _cost
from pilco_casadi.moments import policies as _policies
from pilco_casadi.moments.horizon import MAX_HORIZON_STEPS

__all__ = [
    "Scenario",
    "SCENARIOS",
    "SOLVED_COST",
    "SOLVED_WINDOW_S",
    "MAX_STEPS",
    "get_scenario",
    "load_scenario",
    "immediate_cost",
    "augment_states",
    "is_solved",
    "open_plant",
]

#: Half length (m) of the track of the built-in scenario ``cartpole-track``: the cart stays within +- this.
TRACK_HALF_LENGTH_M = 0.75

#: Default "solved" rule (the README's definitions): the immediate cost stays below this threshold ...
SOLVED_COST = 0.1
#: ... at every step of the trial's last this many seconds.
SOLVED_WINDOW_S = 1.0
#: Most steps a trial (and so its prediction horizon) may have: ``round(duration_s / dt)`` beyond it is refused
#: before anything is allocated (the horizon's own bound, :data:`pilco_casadi.moments.horizon.MAX_HORIZON_STEPS`).
MAX_STEPS = MAX_HORIZON_STEPS


def _names(key: str, value: Any) -> list[str]:
    """A non-empty list of distinct, non-empty variable names (a single string is not a list of names)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise InvalidArgumentError(f"{key}: expected a list of FMU variable names, got {value!r}")
    if not value:
        raise InvalidArgumentError(f"{key}: expected at least one variable name, got []")
    if not all(isinstance(n, str) and n for n in value):
        raise InvalidArgumentError(f"{key}: expected non-empty strings as variable names, got {list(value)!r}")
    if len(set(value)) != len(value):
        raise InvalidArgumentError(f"{key}: expected distinct names, got {list(value)}")
    return list(value)


def _file_name(key: str, value: Any) -> str:
    """A non-empty string usable as part of a file name (no path separator, not ``.`` or ``..``)."""
    if not isinstance(value, str) or not value.strip(". ") or any(c in value for c in "/\\\0"):
        raise InvalidArgumentError(f"{key}: expected a non-empty name without path separators, got {value!r}")
    return value


def _fmu_text(value: Any) -> str:
    """``fmu``: a built-in model name or a path ending in ``.fmu`` (a string or a path-like object)."""
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if not isinstance(value, str) or not (value in MODELS or value.endswith(".fmu")):
        raise InvalidArgumentError(
            f"fmu: expected a built-in model name {sorted(MODELS)} or the path of a .fmu file, got {value!r}")
    return value


def _start_covariance(value: Any, Dx: int) -> np.ndarray:
    """``S0``: a (Dx, Dx) covariance, or a (Dx,) vector of its diagonal."""
    try:
        flat = np.ndim(value) == 1
    except ValueError:  # a ragged list: as_covariance names it
        flat = False
    return as_covariance("S0", np.diag(as_array("S0", value, (Dx,))) if flat else value, Dx)


def _at_least_zero(key: str, value: Any, what: str) -> float:
    out = as_finite_float(key, value)
    if out < 0:
        raise InvalidArgumentError(f"{key}: expected a non-negative {what}, got {value!r}")
    return out


def _choice(key: str, value: Any, options: dict[str, Any]) -> str:
    if not isinstance(value, str) or value not in options:
        raise InvalidArgumentError(f"{key}: expected one of {sorted(options)}, got {value!r}")
    return value


_NOT_LEARN_DEFAULTS = {
    "seed": "a run's seed is its own",
    "trials": "the scenario's own trials field says it",
    "stop_when_solved": "the command's --stop-when-solved says it",
    "stop_rate": "the command's --stop-rate says it, with --stop-when-solved",
    "evaluation": "the robust criterion is the same for every scenario",
    "client": "it says where searches run, not what a run computes",
    "plant": "it says how the plant runs on a machine, not what a run computes",
    "compile": "it says how the horizon is evaluated on a machine, not what a run computes",
}
"""Settings a scenario's ``learn_defaults`` may not change, and why."""


def _learn_defaults(value: Any) -> dict[str, Any]:
    """``learn_defaults``: a mapping of dotted settings keys to JSON values; nested mappings (a TOML table's
    dotted keys, ``starts.n = 2``) are flattened to dotted keys. The keys themselves are checked against the
    settings tree where they are applied."""
    if not isinstance(value, Mapping):
        raise InvalidArgumentError(f"learn_defaults: expected a table of settings keys, such as "
                                   f"{{\"starts.n\": 2}}, got {type(value).__name__}")
    flat: dict[str, Any] = {}

    def walk(table: Mapping, prefix: str) -> None:
        for key, item in table.items():
            if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
                raise InvalidArgumentError(f"learn_defaults: expected keys of the settings such as starts.n, "
                                           f"got {(prefix + str(key))!r}")
            if isinstance(item, Mapping):
                if not item:
                    raise InvalidArgumentError(f"learn_defaults.{prefix}{key}: an empty table; give its keys, such "
                                               f"as {prefix}{key}.n = 2, or leave it out")
                walk(item, f"{prefix}{key}.")
                continue
            name = prefix + key
            if name.split(".")[0] in _NOT_LEARN_DEFAULTS:
                raise InvalidArgumentError(f"learn_defaults.{name}: not a default of a scenario "
                                           f"({_NOT_LEARN_DEFAULTS[name.split('.')[0]]})")
            if name in flat:
                raise InvalidArgumentError(f"learn_defaults.{name}: given twice")
            try:
                item = json.loads(json.dumps(item.tolist() if isinstance(item, (np.ndarray, np.generic)) else item,
                                             allow_nan=False))
            except (TypeError, ValueError):
                raise InvalidArgumentError(f"learn_defaults.{name}: expected a number, text, true/false or a list "
                                           f"of them, got {item!r}") from None
            flat[name] = item

    walk(value, "")
    return flat


def _parameters(value: Any) -> dict[str, float]:
    """``parameters``: FMU parameter name -> finite number (a float)."""
    if not isinstance(value, Mapping):
        raise InvalidArgumentError(f"parameters: expected a table of FMU parameter names and numbers, got {value!r}")
    out = {}
    for name, number in value.items():
        if not isinstance(name, str) or not name:
            raise InvalidArgumentError(f"parameters: expected FMU parameter names (strings), got {name!r}")
        out[name] = as_finite_float(f"parameters.{name}", number)
    return out


def _state_parameters(value: Any, state: list[str], action: list[str], parameters: dict[str, float]) -> dict[str, str]:
    """``state_parameters``: state name -> the name of a distinct FMU parameter that is neither an action, a
    state variable nor one of ``parameters`` (each of those would be set twice, or be no parameter)."""
    if not isinstance(value, Mapping):
        raise InvalidArgumentError(
            f"state_parameters: expected a table of state names and parameter names, got {value!r}")
    out: dict[str, str] = {}
    for name, par in value.items():
        key = f"state_parameters.{name}"
        if name not in state:
            raise InvalidArgumentError(f"state_parameters: {name!r} is not one of the states {state}")
        if not isinstance(par, str) or not par:
            raise InvalidArgumentError(f"{key}: expected the name of an FMU parameter, got {par!r}")
        for role, names in (("an action (an input of the FMU)", action), ("a state variable", state),
                            ("given in parameters too", parameters)):
            if par in names:
                raise InvalidArgumentError(f"{key}: {par!r} is {role}; expected an FMU parameter of its own")
        if par in out.values():
            raise InvalidArgumentError(f"{key}: {par!r} is already the parameter of another state")
        out[name] = par
    return out


@dataclass
class Scenario:
    """A learning problem: plant, start distribution, cost and settings.

    Attributes
    ----------
    name : scenario name (used in output files)
    fmu : a built-in model name ("cartpole", ...) built on demand, or a path to an FMU file
    state : FMU variable names of the state, in the order of every state vector
    action : FMU variable names of the actions
    angles : state indices that are angles; they enter GP and policy as (sin, cos) pairs appended after the
        state, in this order: the augmented state is [x; sin x_i, cos x_i for i in angles]
    dt : sampling time (s); actions are held over each interval (zero-order hold)
    duration_s : length of a trial and of the prediction horizon (s); T = round(duration_s / dt) steps
    mu0 : (Dx,) mean of the start state; S0 : (Dx, Dx) its covariance
    u_max : (U,) action bounds, |u_i| <= u_max_i
    cost_target : (Dxa,) target of the saturating cost on the augmented state
    cost_W : (Dxa, Dxa) weight of the saturating cost c = 1 - exp(-(xa - target)^T W (xa - target) / 2)
    gp_inputs, policy_inputs : indices into the augmented state feeding the GP (followed by the action)
        and the policy
    parameters : FMU parameter values set at instantiation
    state_parameters : for an FMU whose state variables cannot be set: state name -> the FMU parameter that
        the FMU copies into that state at initialisation (see :class:`pilco_casadi.plants.FMUPlant`)
    random_trials : J, the number of initial trials with uniformly random actions
    trials : N, the number of learned trials
    centres : number of RBF centres of the policy (``policy = "rbf"``)
    policy : the policy kind, ``"rbf"`` (the RBF network of eq. 3, default) or ``"linear"`` (``v = W x + b``);
        either is squashed to the action bounds
    cost_kind : the cost kind, ``"saturating"`` (eq. 4, default) or ``"quadratic"``
        (``c = (xa - target)^T W (xa - target)``), with ``cost_target`` and ``cost_W``
    b0 : exploration weight of the first learned trial (eq. 5), scheduled linearly to 0
    start_spread : k, the policy search predicts from N(mu0, k S0) while the trials and their evaluations start
        from N(mu0, S0): 1 (the default) is the paper's objective; k > 1 asks the policy to succeed from a wider
        set of start states than it meets, a margin of robustness (the trials' predicted costs are then those of
        the wider start)
    solved_start_spread : None (the default: ``start_spread`` in every trial), or k' > 0: once a learned trial of
        the run has been solved, every later policy search predicts from N(mu0, k' S0) instead
        (:meth:`search_spread`). A wide start from the first trial can keep the search from finding a swing-up
        at all (``cartpole-hardware`` with k = 2 or 4), while the policies that swing up fail from the start
        states far out: after a solved trial the search has a swing-up to widen. A run that stops at its first
        robust policy changes only where that came after a solved trial that was not robust
    solved_spread_rate : None (the default: any solved learned trial starts the wider search of
        ``solved_start_spread``), or r in (0, 1]: a learned trial starts it when its policy solved at least r of
        its evaluation rollouts (``LearnSettings.evaluation``; a trial that was not evaluated starts it when it was
        solved, :meth:`widens_search`). One solved trial can be luck: a policy that solves 1 of 20 fresh starts
        has no swing-up to widen yet, and a search from the wider start can then lose the swing-up it was
        finding
    solved_spread_cost : None (the default: the policy's predicted cost does not matter), or c in (0, 1]: a learned
        trial starts the wider search of ``solved_start_spread`` only when, besides the rule above, its policy is
        predicted at a cost of at most c times its horizon's steps (its search's objective, from N(mu0,
        ``start_spread`` S0); :meth:`widens_search`). A lucky solved trial of a policy that does not swing up is
        predicted near doing nothing (``cartpole-hardware``: 18.3-20.0 of 25), a swing-up far below (4.5-11.6): a
        wider search from the first has no swing-up to widen, and stays near 20 for trials
    widen_swing_up : False (the default), or True with ``solved_start_spread`` and ``solved_spread_cost``: a learned
        trial before the wider search has started, whose search from N(mu0, ``start_spread`` S0) found a policy
        predicted at most ``solved_spread_cost`` times its horizon's steps (a swing-up), searches again from N(mu0,
        ``solved_start_spread`` S0), starting from that policy, and executes what it finds unless that drops the
        swing-up (``solved_spread_keep``; :meth:`keeps_swing_up`). Without it the first swing-up is executed as
        found from S0, and a run often stops at it: over ``cartpole-hardware`` seeds 80-149, the first robust
        policies found from 2 S0 reached 0.95 held out in 34 of 34 runs, those found from S0 in 20 of 48
    solved_spread_keep : None (the default: the wider search's policy is executed as it is found), or q in (0, 1]:
        in a trial that searches from the wider start, the searched policy's predicted cost from N(mu0,
        ``start_spread`` S0) may rise above that of the policy the search started from (both on the trial's model)
        by at most q times the horizon's steps (each step's cost is at most 1); a search that raises it more has
        dropped the swing-up it was asked to widen, and the trial searches again from N(mu0, ``start_spread``
        S0) (:meth:`keeps_swing_up`). From 2 S0 a swing-up policy is predicted at a cost above doing nothing
        (``cartpole-hardware``: 21.8-23.4 of 25 against about 20), and where the search from there finds no way
        to widen it, it ends at about 20 from both starts: seeds 106, 109 and 116 lost swing-ups predicted at
        4.7-5.3 from S0 that way (the rise 14.4-14.8), while over the 40 runs of seeds 80-119 the searches from
        2 S0 that kept theirs rose by at most 0.63
    horizon_start_s : a horizon curriculum (None, the default, for none: every learned trial predicts and runs
        ``steps``): the first learned trial's policy search predicts ``ceil(horizon_start_s / dt)`` steps (at most
        ``steps``), and the trial runs that many steps on the plant, costing that much experience. After each
        learned trial the horizon grows by ``ceil(horizon_step_s / dt)`` steps, up to ``steps``, when the trial's
        predicted immediate cost at the end of its horizon is at most ``horizon_end_cost``, or when
        ``horizon_patience`` learned trials in a row have had it (:meth:`horizon_steps`). A shorter trial is never
        solved and its policy is not evaluated; GP-MPC trials plan over their own horizon and run ``steps``
    horizon_step_s : see ``horizon_start_s`` (s, positive)
    horizon_end_cost : see ``horizon_start_s`` (units of the cost; the saturating cost lies in [0, 1])
    horizon_patience : see ``horizon_start_s`` (a positive integer)
    noise_std : standard deviation of the measurement noise on recorded states
    solved_cost : a trial is solved when the immediate cost stays below this for the last ``solved_window_s``
    solved_window_s : see ``solved_cost``
    constraints : state constraints held with a probability at every predicted step
        (:class:`~pilco_casadi.learning.constraints.StateConstraint`; ``[[constraints]]`` tables in TOML); the
        policy search holds them (``PolicySearchSettings.constraints``)
    learn_defaults : changes to the defaults of ``pilco-casadi learn`` (and of ``pilco-casadi sweep`` and
        ``benchmarks/learning.py``) for this scenario, by key of the settings tree as in ``--set``:
        ``{"starts.n": 2}`` gives the scenario two policy searches per learned trial unless a command's option
        says otherwise (a ``[learn_defaults]`` table in TOML, ``starts.n = 2``). They are recommendations that
        the scenario's measurements support, not part of the learning problem: the library's own
        :class:`~pilco_casadi.learning.settings.LearnSettings` ignore them, and :meth:`to_dict` (what a
        checkpoint stores) leaves them out, since a run stores the settings they gave. The keys are checked
        when a command applies them (:meth:`LearnSettings.with_changes
        <pilco_casadi.learning.settings.LearnSettings.with_changes>`)
    """

    name: str
    fmu: str
    state: list[str]
    action: list[str]
    angles: list[int]
    dt: float
    duration_s: float
    mu0: np.ndarray
    S0: np.ndarray
    u_max: np.ndarray
    cost_target: np.ndarray
    cost_W: np.ndarray
    gp_inputs: list[int]
    policy_inputs: list[int]
    parameters: dict[str, float] = field(default_factory=dict)
    state_parameters: dict[str, str] = field(default_factory=dict)
    random_trials: int = 1
    trials: int = 15
    centres: int = 50
    b0: float = 0.0
    start_spread: float = 1.0
    solved_start_spread: float | None = None
    solved_spread_rate: float | None = None
    solved_spread_cost: float | None = None
    solved_spread_keep: float | None = None
    widen_swing_up: bool = False
    horizon_start_s: float | None = None
    horizon_step_s: float = 0.5
    horizon_end_cost: float = 0.5
    horizon_patience: int = 2
    noise_std: float = 0.01
    solved_cost: float = SOLVED_COST
    solved_window_s: float = SOLVED_WINDOW_S
    policy: str = "rbf"
    cost_kind: str = "saturating"
    constraints: list[StateConstraint] = field(default_factory=list)
    learn_defaults: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.name = _file_name("name", self.name)
        self.fmu = _fmu_text(self.fmu)
        self.state = _names("state", self.state)
        self.action = _names("action", self.action)
        both = sorted(set(self.state) & set(self.action))
        if both:
            raise InvalidArgumentError(f"action: expected variables other than the states, got {both} in both")
        Dx, U = len(self.state), len(self.action)
        self.angles = as_index_list("angles", self.angles, Dx)
        Dxa = Dx + 2 * len(self.angles)
        self.gp_inputs = as_index_list("gp_inputs", self.gp_inputs, Dxa)
        self.policy_inputs = as_index_list("policy_inputs", self.policy_inputs, Dxa)
        if not self.policy_inputs:
            raise InvalidArgumentError("policy_inputs: expected at least one index into the augmented state, got []")
        self._check_times()
        self.mu0 = as_vector("mu0", self.mu0, Dx)
        self.S0 = _start_covariance(self.S0, Dx)
        self.u_max = as_vector("u_max", self.u_max, U)
        if np.any(self.u_max <= 0):
            raise InvalidArgumentError(f"u_max: expected positive action bounds, got {self.u_max}")
        self.cost_target = as_vector("cost_target", self.cost_target, Dxa)
        self.cost_W = as_covariance("cost_W", self.cost_W, Dxa, what="weight")
        self.parameters = _parameters(self.parameters)
        self.state_parameters = _state_parameters(self.state_parameters, self.state, self.action, self.parameters)
        self.random_trials = as_non_negative_int("random_trials", self.random_trials)
        self.trials = as_non_negative_int("trials", self.trials)
        self.centres = as_positive_int("centres", self.centres)
        if self.random_trials + self.trials < 1:
            raise InvalidArgumentError(
                "random_trials: expected at least one trial in all, got random_trials = trials = 0")
        self.b0 = as_finite_float("b0", self.b0)
        self.start_spread = as_positive_float("start_spread", self.start_spread)
        if self.solved_start_spread is not None:
            self.solved_start_spread = as_positive_float("solved_start_spread", self.solved_start_spread)
        if self.solved_spread_rate is not None:
            if not is_real_number(self.solved_spread_rate) or not 0 < self.solved_spread_rate <= 1:
                raise InvalidArgumentError(f"solved_spread_rate: expected None or a success rate in (0, 1], such as "
                                           f"0.75, got {self.solved_spread_rate!r}")
            self.solved_spread_rate = float(self.solved_spread_rate)
        if self.solved_spread_cost is not None:
            if not is_real_number(self.solved_spread_cost) or not 0 < self.solved_spread_cost <= 1:
                raise InvalidArgumentError(f"solved_spread_cost: expected None or a share of the horizon in (0, 1], "
                                           f"such as 0.5, got {self.solved_spread_cost!r}")
            self.solved_spread_cost = float(self.solved_spread_cost)
        if self.solved_spread_keep is not None:
            if not is_real_number(self.solved_spread_keep) or not 0 < self.solved_spread_keep <= 1:
                raise InvalidArgumentError(f"solved_spread_keep: expected None or a share of the horizon in (0, 1], "
                                           f"such as 0.1, got {self.solved_spread_keep!r}")
            self.solved_spread_keep = float(self.solved_spread_keep)
        if not isinstance(self.widen_swing_up, bool):
            raise InvalidArgumentError(f"widen_swing_up: expected true or false, got {self.widen_swing_up!r}")
        if self.widen_swing_up and (self.solved_start_spread is None or self.solved_spread_cost is None):
            raise InvalidArgumentError("widen_swing_up: needs solved_start_spread (the wider start) and "
                                       "solved_spread_cost (what counts as a swing-up); got "
                                       f"solved_start_spread = {self.solved_start_spread!r}, solved_spread_cost = "
                                       f"{self.solved_spread_cost!r}")
        if self.horizon_start_s is not None:
            self.horizon_start_s = as_positive_float("horizon_start_s", self.horizon_start_s)
        self.horizon_step_s = as_positive_float("horizon_step_s", self.horizon_step_s)
        self.horizon_end_cost = as_finite_float("horizon_end_cost", self.horizon_end_cost)
        self.horizon_patience = as_positive_int("horizon_patience", self.horizon_patience)
        self.noise_std = _at_least_zero("noise_std", self.noise_std, "standard deviation")
        self.solved_cost = as_positive_float("solved_cost", self.solved_cost)
        self.solved_window_s = _at_least_zero("solved_window_s", self.solved_window_s, "number of seconds")
        self.policy = _choice("policy", self.policy, _policies.POLICIES)
        self.cost_kind = _choice("cost_kind", self.cost_kind, _cost.COSTS)
        if not isinstance(self.constraints, (list, tuple)):
            raise InvalidArgumentError(f"constraints: expected a list of StateConstraint, got "
                                       f"{type(self.constraints).__name__}")
        self.constraints = [StateConstraint.from_value(c, f"constraints[{k}]") for k, c in enumerate(self.constraints)]
        constraint_sides(self.constraints, self.state)  # every constrained state is one of the scenario's
        self.learn_defaults = _learn_defaults(self.learn_defaults)

    def _check_times(self) -> None:
        """``dt`` and ``duration_s``: positive finite seconds, at least one and at most :data:`MAX_STEPS` steps."""
        self.dt = as_positive_float("dt", self.dt)
        self.duration_s = as_positive_float("duration_s", self.duration_s)
        if not self.duration_s >= self.dt:
            raise InvalidArgumentError(
                f"duration_s: expected at least one sampling interval ({self.dt} s), got {self.duration_s}")
        steps = self.duration_s / self.dt
        if steps > MAX_STEPS + 0.5:
            raise InvalidArgumentError(
                f"dt: duration_s = {self.duration_s:g} s in steps of dt = {self.dt:g} s makes {steps:.3g} steps; "
                f"a trial and its prediction horizon have at most {MAX_STEPS} steps")

    def policy_object(self) -> _policies.Policy:
        """The policy object of :mod:`pilco_casadi.moments.policies` on this scenario's policy inputs."""
        D = len(self.policy_inputs)
        if self.policy == "linear":
            return _policies.LinearPolicy(D, self.U)
        return _policies.RBFPolicy(D, self.U, int(self.centres))

    def cost_object(self) -> _cost.Cost:
        """The cost object of :mod:`pilco_casadi.moments.costs` of this scenario's ``cost_kind``."""
        return _cost.COSTS[self.cost_kind]()

    @property
    def steps(self) -> int:
        """Number of control steps T of a trial and of the prediction horizon."""
        return int(round(self.duration_s / self.dt))

    def search_spread(self, widened: bool) -> float:
        """k, the policy search's start distribution N(mu0, k S0) in a learned trial: ``start_spread``, or
        ``solved_start_spread`` when it is set and a learned trial before this one started the wider search
        (``widened``: :meth:`widens_search` of an earlier learned trial).
        """
        if widened and self.solved_start_spread is not None:
            return self.solved_start_spread
        return self.start_spread

    def widens_search(self, solved: bool, success_rate: float | None, predicted_cost: float | None,
                      steps: int) -> bool:
        """Whether a learned trial starts the wider search of ``solved_start_spread`` for the trials after it: its
        policy solved at least ``solved_spread_rate`` of its evaluation rollouts (``success_rate``), or, when that
        rate is None or the trial was not evaluated (``success_rate`` None), the trial was ``solved``; and, with
        ``solved_spread_cost``, its policy's ``predicted_cost`` over its horizon of ``steps`` is at most
        ``solved_spread_cost * steps`` (a cost not predicted, None or not finite, is not)."""
        if self.solved_spread_rate is None or success_rate is None:
            widens = solved
        else:
            widens = success_rate >= self.solved_spread_rate
        return widens and self.swings_up(predicted_cost, steps)

    def swings_up(self, predicted_cost: float | None, steps: int) -> bool:
        """Whether a policy predicted at ``predicted_cost`` (from N(mu0, ``start_spread`` S0), over ``steps``) is a
        swing-up for ``solved_spread_cost``: at most ``solved_spread_cost * steps``, finite; always True without
        it."""
        if self.solved_spread_cost is None:
            return True
        return (predicted_cost is not None and math.isfinite(predicted_cost)
                and predicted_cost <= self.solved_spread_cost * steps)

    def keeps_swing_up(self, before: float, after: float, steps: int) -> bool:
        """Whether a search from the wider start is executed (``solved_spread_keep``): it raised the predicted cost
        from N(mu0, ``start_spread`` S0) from ``before`` (the policy it started from) to ``after`` (the policy it
        found), over a horizon of ``steps``, by at most ``solved_spread_keep * steps``; always True without
        ``solved_spread_keep``. A cost that is not finite after (but was before) is a rise."""
        if self.solved_spread_keep is None:
            return True
        if not math.isfinite(after):
            return not math.isfinite(before)
        return not math.isfinite(before) or after - before <= self.solved_spread_keep * steps

    def horizon_steps(self, end_costs: list[float | None]) -> int:
        """The horizon (steps) of the next learned trial under the scenario's horizon curriculum.

        Parameters
        ----------
        end_costs : the predicted immediate cost at the end of the horizon of each learned trial so far, in
            order (None where it was not finite, which never grows the horizon by itself)

        Returns
        -------
        int
            ``steps`` without a curriculum (``horizon_start_s`` None), else the horizon its rule gives after
            those trials (see ``horizon_start_s``).
        """
        if self.horizon_start_s is None:
            return self.steps
        steps = min(self.steps, max(1, math.ceil(self.horizon_start_s / self.dt - 1e-9)))
        grow = max(1, math.ceil(self.horizon_step_s / self.dt - 1e-9))
        kept = 0
        for end_cost in end_costs:
            kept += 1
            if steps < self.steps and ((end_cost is not None and end_cost <= self.horizon_end_cost)
                                       or kept >= self.horizon_patience):
                steps, kept = min(self.steps, steps + grow), 0
        return steps

    @property
    def Dx(self) -> int:
        return len(self.state)

    @property
    def U(self) -> int:
        return len(self.action)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dictionary of the learning problem (what a checkpoint stores): every field
        but ``learn_defaults``, whose effect a run stores in its settings."""
        d = dataclasses.asdict(self)
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items() if k != "learn_defaults"}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """The scenario of :meth:`to_dict`'s layout (e.g. a checkpoint's), validated.

        Raises
        ------
        ValueError
            On unknown or missing keys, naming them, and on any invalid value.
        """
        if not isinstance(data, dict):
            raise InvalidArgumentError(f"scenario: expected a dict, got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields)
        if unknown:
            raise InvalidArgumentError(f"scenario: unknown keys {sorted(unknown)}; known keys are {sorted(fields)}")
        missing = {n for n, f in fields.items()
                   if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING} - set(data)
        if missing:
            raise InvalidArgumentError(f"scenario: missing keys {sorted(missing)}")
        return cls(**data)


def augment_states(states: np.ndarray, angles: list[int]) -> np.ndarray:
    """Deterministic augmentation: (N, Dx) states -> (N, Dx + 2k) [x, sin x_i, cos x_i for i in angles]."""
    if not angles:
        return states
    return np.hstack([states, np.stack([f(states[:, i]) for i in angles for f in (np.sin, np.cos)], axis=1)])


def immediate_cost(scenario: Scenario, states: np.ndarray) -> np.ndarray:
    """Immediate cost of deterministic states.

    Parameters
    ----------
    scenario : Scenario
    states : (N, Dx) array

    Returns
    -------
    (N,) array of the scenario's cost of each augmented state xa (saturating: c = 1 - exp(-(xa - target)^T W
    (xa - target) / 2); quadratic: c = (xa - target)^T W (xa - target))
    """
    states = as_matrix("states", states, None, scenario.Dx)
    d = augment_states(states, scenario.angles) - scenario.cost_target
    return scenario.cost_object().value(d, scenario.cost_W)


def is_solved(scenario: Scenario, times: np.ndarray, costs: np.ndarray) -> bool:
    """True when the immediate cost stays below ``scenario.solved_cost`` at every step of the last
    ``solved_window_s`` seconds of a complete trial (the project's definition of a solved trial)."""
    times = np.asarray(times, dtype=float)
    costs = np.asarray(costs, dtype=float)
    if len(times) < scenario.steps + 1:
        return False
    last = times >= times[-1] - scenario.solved_window_s - 1e-9
    return bool(np.all(costs[last] < scenario.solved_cost))


def open_plant(scenario: Scenario, path: str | os.PathLike | None = None, **plant_options: Any) -> Any:
    """The scenario's plant as an :class:`~pilco_casadi.plants.plant.FMUPlant` (built-in FMUs built on demand).

    Parameters
    ----------
    scenario : its FMU, variables, sampling time, parameters, state parameters, action bounds and cost
    path : another FMU file of the same plant to open instead of ``scenario.fmu``
    **plant_options : further arguments of ``FMUPlant`` (``step_timeout_s``, ``trial_timeout_s``, ``isolation``)
    """
    from pilco_casadi.plants.build import fmu_path
    from pilco_casadi.plants.plant import FMUPlant

    if path is None:
        path = Path(scenario.fmu) if scenario.fmu.endswith(".fmu") else fmu_path(scenario.fmu)
    return FMUPlant(path, scenario.state, scenario.action, scenario.dt, scenario.parameters or None,
                    action_bounds=(-scenario.u_max, scenario.u_max),
                    cost=lambda x: float(immediate_cost(scenario, np.asarray(x)[None])[0]),
                    state_parameters=scenario.state_parameters or None, **plant_options)


def _tip_cost(model: str, state: list[str], angles: list[int], width: float,
              parameters: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(target, W) of the tip-distance cost of a built-in model on the augmented state.

    The tip map comes from the model's geometry with the given parameter values; the target puts the cart
    at 0 and every link upright (its angle entries pi, its sin / cos entries 0 / -1).
    """
    tip = get_model(model, **(parameters or {})).tip_map(state, angles)
    target = _cost.embed_target(tip.z_target, tip.dim, tip.index)
    for i, value in tip.upright.items():
        target[i] = value
    return target, _cost.tip_distance_W(tip.Cm, width, tip.dim, tip.index)


#: The cart-pole's policy search predicts from N(mu0, 2 S0): its policies then succeed from more of the start states
#: they meet (benchmarks/learning.py, the README's figures; the paper's objective is start_spread = 1).
CARTPOLE_START_SPREAD = 2.0


def _cartpole() -> Scenario:
    """The cart-pole swing-up of the paper's simulation (section 3): 10 Hz, 4 s trials, cost width 0.25 m.

    The policy search predicts from 2 S0 (``start_spread``). The learn command limits the competing searches
    on a stall (``learn_defaults``: ``stall.compete_limit = 2``, ``stall.compete_close = 0.25``): the three runs of
    the seeds 20-79 that the competing restart left stuck (63, 66 and 76) each kept a policy predicted at 27-30 of
    40 that solved no evaluation rollout, because it won every competing search by 11-23 % of the fresh
    search's objective. After two such wins in a row the next search starts from fresh policies alone. Replayed
    on the records of the other 57 runs, the limit fires in none, so they are the same runs; the three become
    robust after 48, 40 and 44 s (seed 76 unseen when the limit was chosen on 63 and 66; the README's figures).
    """
    # augmented state [x, dx, theta, dtheta, sin theta, cos theta]: the tip depends on (x, sin, cos)
    state, angles = ["x", "dx", "theta", "dtheta"], [2]
    target, W = _tip_cost("cartpole", state, angles, 0.25)
    return Scenario(
        name="cartpole", fmu="cartpole", state=state, action=["u"], angles=angles,
        dt=0.1, duration_s=4.0, mu0=np.zeros(4), S0=np.full(4, 0.1**2), u_max=np.array([10.0]),
        cost_target=target, cost_W=W, start_spread=CARTPOLE_START_SPREAD,
        gp_inputs=[0, 1, 3, 4, 5], policy_inputs=[0, 1, 3, 4, 5], random_trials=1, trials=15, centres=50,
        learn_defaults={"stall.compete_limit": 2, "stall.compete_close": 0.25},
    )


#: The lab cart-pole of ``cartpole-hardware`` as parameters of the cart-pole model: a Quanser IP02 linear cart
#: with a pole of the paper's length, scaled from Quanser's 0.3365 m "medium" single pendulum (see
#: :func:`_cartpole_hardware`).
HARDWARE_CARTPOLE = {"m_cart": 0.57, "m_pole": round(0.127 * 0.125 / 0.3365, 4), "l": 0.125, "b": 4.3}


def _cartpole_hardware() -> Scenario:
    """The paper's hardware cart-pole (section B) in simulation: the cart-pole model with the parameters of a
    typical lab cart-pole and the paper's settings.

    The paper's settings: pendulum length about 0.125 m, 10 Hz, cost width 1/a = 0.07 m, |u| <= 10 N, two
    random trials of 2.5 s and trials of 2.5 s (it was solved after 17.5 s of experience, the fifth learned
    trial). The paper gives no masses or friction; they are those of the most common teaching cart-pole, a
    Quanser IP02 linear servo cart with a single pendulum:

    - cart: mass 0.57 kg (the IP02 cart without its extra weight) and equivalent viscous damping 4.3 N.s/m
      seen at the motor pinion (the model parameters of Quanser's "IP02 Linear Motion Servo Plant" user
      manual);
    - pole: Quanser's pendulums are 0.3365 m ("medium", 0.127 kg) and 0.6413 m long ("IP01 and IP02 Single
      Inverted Pendulum User Manual", Table 6); none is 0.125 m, so the pole is the medium pendulum cut to
      0.125 m at the same mass per length: 0.127 kg x 0.125 / 0.3365 = 0.0472 kg. Its centre of gravity,
      0.1778 m from the pivot of the 0.3365 m pendulum (0.53 of the length), is close to the half length of the
      model's uniform rod.

    The start distribution and the RBF policy are those of the simulated cart-pole (S0 = 0.1^2 I, 50 centres);
    N = 15 learned trials, as there. Unlike there, the policy search predicts from S0 itself until a trial is
    solved: with this cost width, no measured seed was solved from a wider start (seeds 20-22 from 4 S0 in their
    15 learned trials, seed 20 from 2 S0 in the 14 it ran before it was stopped; the README's figures).

    The learn command makes two policy searches per learned trial here (``learn_defaults``, ``starts.n = 2``):
    over seeds 20-59, 37 of 40 runs ended robust with two against 33 of 40 with one (on the tuning seeds 20-29,
    10 of 10 against 9 of 10), after a median of 15-17.5 s of experience against 16.25-22.5 s; on the seeds 60-79,
    measured after the change, 18 of 20 (the README's figures). Its second search doubles the processor time of a
    trial, which this small task affords.

    Once a learned trial is solved, the search predicts from 2 S0 (``solved_start_spread``): the robust policies'
    held-out failures were mostly swing-ups lost from start states far out (61 of 88 failed rollouts, from a
    median of 2.75 standard deviations out), which a search from S0 alone does not ask the policy to handle, and
    a search from 2 S0 from the first trial on found no swing-up. On the seeds 90-99, measured after the choice
    (made on 80-89), the policies at which the learn command stops (the first robust ones) reach 0.95 held out in
    7 of 10 runs against 5 of 10 before, after a median of 20 s of experience against 17.5 s (the README's
    figures). Any solved trial starts the wider search, a lucky one too, which made some runs robust later; a start
    at an evaluated success of 0.75 instead (``solved_spread_rate``) changed 4 of the unseen runs of 100-119: 3
    robust sooner, 3 of the 4 less robust held out, so it is a setting, not this scenario's default.

    A search from 2 S0 that drops the swing-up it was to widen is made again from S0 (``solved_spread_keep = 0.1``:
    its policy predicted from S0 at more than 2.5 of the 25 steps above the one it started from). Over the 50 runs
    of seeds 80-129 that changes 4 (``benchmarks/spread_keep.py``): seed 116, not robust without it, is robust
    after 40 s; seeds 106 and 109 reach 20 of 20 a trial and two trials sooner; seed 120 (unseen) 5 s sooner. The
    other 46 runs are the same (the README's figures).

    The wider search waits for a policy predicted to swing up (``solved_spread_cost = 0.5``: at most 12.5 of the 25
    steps from S0), and the first such policy is searched again from 2 S0 within its trial (``widen_swing_up``).
    The trials that started the wider search fall into two groups: swing-ups predicted at 4.5-11.6 (all but two at
    most 6.7), and policies solved by luck, predicted at 18.3-20.0 (17 of 60 runs of seeds 80-139), whose searches
    from 2 S0 then stayed near 20 for up to 11 trials. And the first robust policies found from 2 S0 reached 0.95
    held out in 34 of 34 runs, those found from S0 in 20 of 48 (seeds 80-149). Both rules were chosen on those
    seeds. On the unseen seeds 150-159 they gave 9 of 10 robust runs after a median of 17.5 s, 8 of the 9 at least
    0.95 held out, against 9 of 10 after 20 s, 6 of 9 at 0.95; on the unseen seeds 160-169, measured after the
    change, 10 of 10 robust after a median of 15 s, 8 of 10 at 0.95 (the README's figures).
    """
    state, angles = ["x", "dx", "theta", "dtheta"], [2]
    target, W = _tip_cost("cartpole", state, angles, 0.07, HARDWARE_CARTPOLE)
    return Scenario(
        name="cartpole-hardware", fmu="cartpole", state=state, action=["u"], angles=angles,
        dt=0.1, duration_s=2.5, mu0=np.zeros(4), S0=np.full(4, 0.1**2), u_max=np.array([10.0]),
        cost_target=target, cost_W=W, parameters=dict(HARDWARE_CARTPOLE),
        gp_inputs=[0, 1, 3, 4, 5], policy_inputs=[0, 1, 3, 4, 5], random_trials=2, trials=15, centres=50,
        solved_start_spread=2.0, solved_spread_cost=0.5, solved_spread_keep=0.1, widen_swing_up=True,
        learn_defaults={"starts.n": 2},
    )


def _cartpole_track() -> Scenario:
    # the cart-pole on a track of +-TRACK_HALF_LENGTH_M: the cart held within it with probability >= 0.95 at
    # every predicted step (the unconstrained cart-pole's policies leave it; benchmarks/track.py measures how far)
    # the policy search predicts from S0 itself, as in the measurements of benchmarks/track.py; no compete limit
    # (learn_defaults): the constrained search restarts on a stall instead of competing
    return _cartpole().replace(name="cartpole-track", start_spread=1.0, learn_defaults={}, constraints=[
        StateConstraint("x", -TRACK_HALF_LENGTH_M, TRACK_HALF_LENGTH_M, delta=0.05)])


def _pendulum() -> Scenario:
    # augmented state [theta, dtheta, sin theta, cos theta]
    state, angles = ["theta", "dtheta"], [0]
    target, W = _tip_cost("pendulum", state, angles, 0.5)
    return Scenario(
        name="pendulum", fmu="pendulum", state=state, action=["u"], angles=angles,
        dt=0.1, duration_s=4.0, mu0=np.zeros(2), S0=np.full(2, 0.01), u_max=np.array([2.5]),
        cost_target=target, cost_W=W,
        gp_inputs=[1, 2, 3], policy_inputs=[1, 2, 3], random_trials=1, trials=10, centres=30,
    )


def _two_link(name: str, action: list[str], dt: float, u_max: list[float], b0: float, trials: int) -> Scenario:
    # augmented state [th1, th2, dth1, dth2, s1, c1, s2, c2]: the outer tip depends on (s1, c1, s2, c2)
    state, angles = ["theta1", "theta2", "dtheta1", "dtheta2"], [0, 1]
    target, W = _tip_cost(name, state, angles, 0.5)
    return Scenario(
        name=name, fmu=name, state=state, action=action, angles=angles,
        dt=dt, duration_s=3.0, mu0=np.array([0.0, 0.0, 0.0, 0.0]),
        S0=np.array([0.01, 0.01, 0.1, 0.1]) ** 2, u_max=np.array(u_max),
        cost_target=target, cost_W=W,
        gp_inputs=[2, 3, 4, 5, 6, 7], policy_inputs=[2, 3, 4, 5, 6, 7], random_trials=1, trials=trials,
        centres=100, b0=b0,
    )


SCENARIOS = {
    "cartpole": _cartpole,
    "cartpole-hardware": _cartpole_hardware,
    "cartpole-track": _cartpole_track,
    "pendulum": _pendulum,
    # N = 40 learned trials for the pendubot as in the reference implementation (the paper gives no N)
    "pendubot": lambda: _two_link("pendubot", ["u"], 0.075, [3.5], -0.2, 40),
    "double-pendulum": lambda: _two_link("double_pendulum", ["u1", "u2"], 0.1, [2.0, 2.0], -0.2, 30),
}


def get_scenario(name: str) -> Scenario:
    """A built-in scenario by name, or a TOML scenario file by path."""
    if name in SCENARIOS:
        return SCENARIOS[name]()
    if name.endswith(".toml") or Path(name).is_file():
        return load_scenario(name)
    raise InvalidArgumentError(f"scenario: expected one of {sorted(SCENARIOS)} or a path to a .toml file, got {name!r}")


_TOML_KEYS = {f.name for f in dataclasses.fields(Scenario)} - {"cost_target", "cost_W", "cost_kind"} | {"cost"}
_REQUIRED = {"name", "fmu", "state", "action", "dt", "duration_s", "mu0", "S0", "u_max", "cost"}


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file (format in the module docstring).

    Raises
    ------
    FileNotFoundError
        When the file does not exist.
    InvalidArgumentError
        A one-line message naming the file and the key: on a file that is not TOML, on unknown or missing
        keys, and on any invalid value (a wrong type, NaN or inf where a finite number is meant, a value out
        of range).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scenario file {path} does not exist")
    raw = _read_toml(path)
    unknown = set(raw) - _TOML_KEYS
    if unknown:
        raise InvalidArgumentError(f"{path}: unknown keys {sorted(unknown)}; allowed keys are {sorted(_TOML_KEYS)}")
    missing = _REQUIRED - set(raw)
    if missing:
        raise InvalidArgumentError(f"{path}: missing keys {sorted(missing)}")
    try:
        return _scenario_of_table(path, raw)
    except InvalidArgumentError as exc:
        raise InvalidArgumentError(f"{path}: {exc}") from None


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidArgumentError(f"{path}: not a valid TOML file: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InvalidArgumentError(f"{path}: not a valid TOML file (not UTF-8 text: {exc.reason})") from None


def _scenario_of_table(path: Path, raw: dict[str, Any]) -> Scenario:
    """The scenario of a TOML file's table (keys checked): the keys the cost and the defaults read are
    validated first, everything else by :class:`Scenario`."""
    cost = raw.pop("cost")
    fmu = _fmu_text(raw.pop("fmu"))
    if fmu.endswith(".fmu") and not Path(fmu).is_absolute():
        fmu = str((path.parent / fmu).resolve())
    raw["state"] = _names("state", raw["state"])
    raw["angles"] = as_index_list("angles", raw.get("angles", []), len(raw["state"]))
    raw["parameters"] = _parameters(raw.get("parameters", {}))
    Dxa = len(raw["state"]) + 2 * len(raw["angles"])
    raw.setdefault("gp_inputs", list(range(Dxa)))
    raw.setdefault("policy_inputs", list(range(Dxa)))
    target, W = _toml_cost(cost, fmu, raw)
    if "kind" in cost:
        raw["cost_kind"] = cost["kind"]
    return Scenario(fmu=fmu, cost_target=target, cost_W=W, **raw)


def _toml_cost(cost: Any, fmu: str, raw: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(target, W) of a TOML file's ``[cost]`` table: ``target`` with ``W`` or ``tip`` and ``width``, or, for
    an ``fmu`` naming a built-in model, ``width`` alone (tip map and target from the model's geometry with
    the scenario's ``parameters``; a given ``target`` replaces the upright one)."""
    if not isinstance(cost, dict):
        raise InvalidArgumentError("[cost] needs 'target' and either 'W' or 'tip' with 'width'")
    extra = set(cost) - {"target", "W", "tip", "width", "kind"}
    if extra:
        raise InvalidArgumentError(f"unknown keys in [cost]: {sorted(extra)}")
    width = as_positive_float("cost.width", cost["width"]) if "width" in cost else None
    target = as_vector("cost.target", cost["target"]) if "target" in cost else None
    if "W" not in cost and "tip" not in cost and width is not None and fmu in MODELS:
        tip_target, W = _tip_cost(fmu, raw["state"], raw["angles"], width, raw["parameters"])
        return (tip_target if target is None else target), W
    if target is None:
        alone = "" if fmu in MODELS else f" ('width' alone only with an fmu among {sorted(MODELS)})"
        raise InvalidArgumentError(f"[cost] needs 'target' and either 'W' or 'tip' with 'width'{alone}")
    if "W" in cost:
        W = as_covariance("cost.W", cost["W"], target.shape[0], what="weight")
    elif "tip" in cost and width is not None:
        W = _cost.tip_distance_W(as_matrix("cost.tip", cost["tip"], None, target.shape[0]), width)
    else:
        raise InvalidArgumentError("[cost] needs 'W', or 'tip' and 'width'")
    return target, W
