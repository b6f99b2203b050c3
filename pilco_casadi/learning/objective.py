"""The policy-search problem of one learned trial: GP training data, the horizon on the trained model, the
objective J(theta) with its gradient, and the prediction of a policy.

:func:`value_problem` turns a trained dynamics model into a :class:`ValueProblem`: the horizon structure (GP
data padded to a size bucket, so later trials reuse the graph), the fixed inputs of the value function (start
distribution, bounds, cost, GP data, converted to ``casadi.DM`` once) and the value function itself, evaluated
on the learner's evaluation path (:class:`~pilco_casadi.moments.compiled.BackgroundValueFunction`: the native
kernels until the value function compiled as a whole is loaded, the same numbers bit for bit).
:meth:`ValueProblem.objective` evaluates eq. 5 and its gradient and raises
:class:`~pilco_casadi.errors.NonFiniteObjectiveError` when either is not finite or CasADi's evaluation
fails numerically (a native kernel meeting an infinity); any other error (a wiring error such as a shape
mismatch) propagates as what it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pilco_casadi.errors import InvalidArgumentError, NonFiniteObjectiveError
from pilco_casadi.learning.scenarios import Scenario, augment_states
from pilco_casadi.moments import compiled as _compiled
from pilco_casadi.moments import horizon as _horizon
from pilco_casadi.moments.compiled import CompileSettings
from pilco_casadi.plants.trajectory import Trajectory

__all__ = [
    "training_data",
    "horizon_structure",
    "exploration_weight",
    "ValueProblem",
    "value_problem",
    "stacked_blocks",
]


def training_data(scenario: Scenario, trajectories: Sequence[Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    """GP training set from recorded (noisy) trajectories.

    Returns
    -------
    X : (n, len(gp_inputs) + U) array, [augmented observed state at t, indexed by gp_inputs; action at t]
    Y : (n, Dx) array, observed state differences x_{t+1} - x_t
    """
    Xs, Ys = [], []
    for tr in trajectories:
        if tr.n_steps == 0:
            continue
        XU, Y = tr.transitions(observed=True)
        xa = augment_states(XU[:, : scenario.Dx], scenario.angles)[:, scenario.gp_inputs]
        Xs.append(np.hstack([xa, XU[:, scenario.Dx :]]))
        Ys.append(Y)
    return np.vstack(Xs), np.vstack(Ys)


def horizon_structure(scenario: Scenario, n: int, steps: int | None = None) -> _horizon.Structure:
    """The horizon structure of a scenario for a GP of ``n`` points (its policy and cost objects included), over
    ``steps`` steps (None: the scenario's ``steps``)."""
    return _horizon.Structure(
        n=n, Dx=scenario.Dx, U=scenario.U, T=scenario.steps if steps is None else steps, angles=tuple(scenario.angles),
        gp_inputs=tuple(scenario.gp_inputs), policy_inputs=tuple(scenario.policy_inputs),
        policy=scenario.policy_object(), cost=scenario.cost_object(),
    )


def exploration_weight(trial: int, n_trials: int, b0: float) -> float:
    """Exploration weight b of eq. 5 for a policy search before trial ``trial`` (0-based) of ``n_trials``.

    b goes linearly from ``b0`` (first learned trial) to 0 (last learned trial); with one trial it is 0.
    """
    if n_trials < 1 or not 0 <= trial < n_trials:
        raise InvalidArgumentError(f"trial: expected 0 <= trial < n_trials = {n_trials}, got {trial}")
    if n_trials == 1:
        return 0.0
    return float(b0) * (1.0 - trial / (n_trials - 1))


def _numerical_failure(exc: RuntimeError) -> bool:
    """Whether a CasADi error is a numerical evaluation failure (not a wiring error such as a wrong shape)."""
    return str(exc).rstrip().endswith("Evaluation failed")


@dataclass
class ValueProblem:
    """The policy-search objective of one trained model.

    Attributes
    ----------
    structure : the horizon structure (GP data padded to the learner's size bucket)
    fixed : the fixed inputs of ``value`` as ``casadi.DM`` (start distribution, bounds, cost, GP data)
    value : casadi.Function of ``theta``, ``b`` and ``**fixed`` with outputs ``J`` and ``dJ``: the one the
        last evaluation used
    evaluator : the learner's evaluation path (:class:`~pilco_casadi.moments.compiled.BackgroundValueFunction`:
        the native kernels until the whole-function library is there, the same numbers bit for bit), or None
        to evaluate ``value`` itself
    """

    structure: _horizon.Structure
    fixed: dict[str, ca.DM]
    value: ca.Function
    evaluator: _compiled.BackgroundValueFunction | None = None

    def objective(self, theta: np.ndarray, b: float) -> tuple[float, np.ndarray]:
        """``J`` of eq. 5 (exploration weight ``b``) and its gradient (n_theta,) at ``theta``.

        Raises
        ------
        NonFiniteObjectiveError
            When J or its gradient is NaN or inf there, or CasADi's evaluation failed numerically.
        """
        try:
            if self.evaluator is not None:
                self.value = self.evaluator.function
                r = self.evaluator.evaluate(theta=theta, b=b, **self.fixed)
            else:
                r = self.value(theta=theta, b=b, **self.fixed)
        except RuntimeError as exc:
            if not _numerical_failure(exc):
                raise
            last = str(exc).splitlines()[-1]
            raise NonFiniteObjectiveError(f"the evaluation of J failed numerically: {last}") from exc
        J, dJ = float(r["J"]), np.asarray(r["dJ"]).ravel()
        if not (np.isfinite(J) and np.all(np.isfinite(dJ))):
            raise NonFiniteObjectiveError(f"J = {J} or its gradient is not finite")
        return J, dJ

    def predict(self, theta: np.ndarray) -> dict[str, Any]:
        """The horizon prediction (b = 0) of the policy ``theta``: ``M`` (T+1, E), ``S`` (T+1, E, E),
        ``cost_mean`` and ``cost_var`` (T+1,), ``J`` (the sum of the expected costs of steps 1..T) and
        ``lost_step`` (:func:`pilco_casadi.moments.horizon.lost_track_step`)."""
        st = self.structure
        r = _horizon.horizon_function(st)(**self.fixed, b=0, theta=theta)
        E, T1 = st.Dx, st.T + 1
        S = np.asarray(r["S"]).reshape(E, T1, E).transpose(1, 0, 2)  # the blocks of steps 0..T side by side
        cost_mean = np.asarray(r["cost_mean"]).ravel()
        return dict(M=np.asarray(r["M"]).T, S=S, cost_mean=cost_mean, cost_var=np.asarray(r["cost_var"]).ravel(),
                    J=float(np.sum(cost_mean[1:])), lost_step=_horizon.lost_track_step(S, st.angles))


def value_problem(scenario: Scenario, gp: Any, compile_settings: CompileSettings | None = None,
                  steps: int | None = None, spread: float | None = None) -> ValueProblem:
    """The policy-search objective of the learner for a trained dynamics model.

    Parameters
    ----------
    scenario : Scenario
    gp : a fitted GPModel or SparseGPModel (its ``moment_inputs()``; n = M inducing inputs for the sparse one)
    compile_settings : the native code's settings; with ``enabled=False`` the value function runs on
        CasADi's virtual machine alone; ``value_function`` chooses the evaluation path (``"compiled"``: the
        native kernels until the value function compiled as a whole is loaded, from the disk cache or built
        in the background; ``"kernels"``: the native kernels throughout; the same numbers either way)
    steps : the horizon (None: the scenario's)
    spread : k of the start distribution N(mu0, k S0) (None: the scenario's ``start_spread``; the learner passes
        :meth:`~pilco_casadi.learning.scenarios.Scenario.search_spread` of the trial)

    Returns
    -------
    ValueProblem
        The prediction starts from N(mu0, k S0), k = ``spread``. The fixed inputs are
        converted to DM once, since converting the n x nE matrices costs more than an
        evaluation at large n.
    """
    data = gp.moment_inputs()
    n_pad = _compiled.padded_size(data["X"].shape[0])
    data = _compiled.pad_gp_data(data, n_pad)
    structure = horizon_structure(scenario, n_pad, steps)
    k = scenario.start_spread if spread is None else float(spread)
    inputs = dict(mu0=scenario.mu0, S0=k * scenario.S0, u_max=scenario.u_max,
                  target=scenario.cost_target, W=scenario.cost_W, **data)
    fixed = {k: ca.DM(v) for k, v in inputs.items()}
    evaluator = _compiled.background_value_function(structure, compile_settings or CompileSettings())
    return ValueProblem(structure, fixed, evaluator.function, evaluator)


def stacked_blocks(S: np.ndarray) -> np.ndarray:
    """(T+1, E, E) covariances as the prediction files store them: the blocks side by side, (E, (T+1) E)."""
    return S.transpose(1, 0, 2).reshape(S.shape[1], -1)
