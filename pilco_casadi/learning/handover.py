"""The hand-over to an LQR gain near the goal: a hybrid policy, one CasADi Function with the switch inside.

A swing-up policy that brings the system near the goal must then hold it there, and a policy learned from a
few trials often holds it only from the states its trials visited. With the hand-over, the executed policy is

    u(x) = clip(u_eq - K dx, -u_max, u_max)   when  dx^T P dx <= c   (dx = x - x_eq, angles wrapped to (-pi, pi])
    u(x) = pi(x)                                otherwise (the searched policy),

where ``K`` and ``P`` are the discrete LQR gain and Riccati solution (``control.dlqr``) of the **learned GP
model's** mean dynamics linearised at the goal, ``x_{t+1} = x_t + E[f(x_t, u_t)]``: the data decide it, as they
decide everything else in PILCO, and no plant model is needed. The LQR weights are the cost's own:
``Q = J^T W J`` (the saturating cost's quadratic approximation at the goal, :func:`quadratic_cost_weights`) plus
a small floor, and ``R = r diag(u_max)^-2``.

The switch region is the sublevel set ``dx^T P dx <= c`` with ``c = region * c_sat``, where ``c_sat`` is the largest
level on which the LQR action never exceeds the bounds (``c_sat = min_i u_max_i^2 / (K_i P^-1 K_i^T)``). On the
linear model that set is invariant and every state in it converges to the goal, since ``V = dx^T P dx`` decreases
along the unsaturated closed loop; ``region < 1`` leaves a margin for the model's nonlinearity.

No hand-over is built (the trial runs the searched policy alone, and the record says why) when the model does
not know the goal: its latent standard deviation at (x_eq, u_eq) is more than ``max_goal_uncertainty`` of its prior
standard deviation in some output, or the linearisation is not stabilisable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pilco_casadi._util.validation import as_positive_float, as_vector
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.gp.kernels import se_kernel_column
from pilco_casadi.learning.scenarios import Scenario, augment_states

__all__ = ["HANDOVER_MODES", "HandoverSettings", "Handover", "quadratic_cost_weights", "gp_linearisation",
           "lqr_handover", "design_handover", "hybrid_policy", "executed_policy", "handover_steps"]

HANDOVER_MODES = ("off", "lqr")
"""``"off"``: the searched policy alone (the paper's Algorithm 1); ``"lqr"``: the hybrid policy of this module."""


@dataclass
class HandoverSettings:
    """The hand-over to an LQR gain near the goal (off by default, as in the paper).

    Attributes
    ----------
    mode : one of :data:`HANDOVER_MODES`
    region : the switch region's level as a share of the largest unsaturated level ``c_sat``, in (0, 1]
    lqr_R : the LQR input weight is ``R = lqr_R * diag(u_max)^-2`` (a full-scale action costs ``lqr_R``), as in
        :class:`~pilco_casadi.analysis.CheckSettings`
    lqr_Q_floor : added to the cost's quadratic weights, ``Q = J^T W J + lqr_Q_floor * I``, so that every state
        is weighted
    max_goal_uncertainty : the model knows the goal when its latent standard deviation at (x_eq, u_eq) is at
        most this share of its prior (signal) standard deviation in every output, in (0, 1]
    """

    mode: str = "off"
    region: float = 0.5
    lqr_R: float = 1.0
    lqr_Q_floor: float = 1e-3
    max_goal_uncertainty: float = 0.2

    def __post_init__(self) -> None:
        if not isinstance(self.mode, str) or self.mode not in HANDOVER_MODES:
            raise InvalidArgumentError(f"handover.mode: expected one of {HANDOVER_MODES}, got {self.mode!r}")
        for name in ("region", "max_goal_uncertainty"):
            value = as_positive_float(f"handover.{name}", getattr(self, name))
            if value > 1.0:
                raise InvalidArgumentError(f"handover.{name}: expected a number in (0, 1], got {value!r}")
            setattr(self, name, value)
        self.lqr_R = as_positive_float("handover.lqr_R", self.lqr_R)
        self.lqr_Q_floor = as_positive_float("handover.lqr_Q_floor", self.lqr_Q_floor)


@dataclass
class Handover:
    """An LQR hand-over at the goal (what :func:`hybrid_policy` switches to).

    Attributes
    ----------
    x_eq : (Dx,) the goal state; u_eq : (U,) its action
    K : (U, Dx) gain, ``u = u_eq - K dx`` (python-control's sign)
    P : (Dx, Dx) the Riccati solution, the switch region's shape
    level : c, the switch region is ``dx^T P dx <= c``
    A, B : (Dx, Dx), (Dx, U) the linearised model the gain was designed on
    goal_uncertainty : (Dx,) the model's latent standard deviation at the goal over its prior one, per output
    """

    x_eq: np.ndarray
    u_eq: np.ndarray
    K: np.ndarray
    P: np.ndarray
    level: float
    A: np.ndarray
    B: np.ndarray
    goal_uncertainty: np.ndarray

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable facts of the hand-over (its gain, level and the linear closed loop's radius)."""
        radius = float(np.max(np.abs(np.linalg.eigvals(self.A - self.B @ self.K))))
        return {"used": True, "gain": self.K.tolist(), "level": self.level, "closed_loop_radius": radius,
                "goal_uncertainty": float(np.max(self.goal_uncertainty))}


def quadratic_cost_weights(scenario: Scenario, x_eq: Any) -> np.ndarray:
    """State weight Q of the quadratic approximation of the scenario's saturating cost at ``x_eq``.

    Parameters
    ----------
    scenario : Scenario
    x_eq : array_like, shape (Dx,)

    Returns
    -------
    numpy.ndarray, shape (Dx, Dx)
        ``Q = J^T W J`` with ``J = d xa / dx`` the Jacobian of the (sin, cos) augmentation at ``x_eq``:
        near the target, ``c(x) = (xa - target)^T W (xa - target) / 2 + O(|dx|^3)`` and
        ``xa - target = J dx + O(|dx|^2)``, so the cost is ``dx^T Q dx / 2`` to second order.
    """
    x = as_vector("x_eq", x_eq, scenario.Dx)
    Dx = scenario.Dx
    J = np.zeros((Dx + 2 * len(scenario.angles), Dx))
    J[:Dx, :Dx] = np.eye(Dx)
    for k, i in enumerate(scenario.angles):
        J[Dx + 2 * k, i] = math.cos(x[i])
        J[Dx + 2 * k + 1, i] = -math.sin(x[i])
    Q = J.T @ scenario.cost_W @ J
    return 0.5 * (Q + Q.T)


def _mean_step(scenario: Scenario, gp: Any) -> ca.Function:
    """``step(x, u) -> x + E[f(x, u)]``, the GP's mean prediction of the next state, as a CasADi Function.

    The mean of the full GP and of FITC is ``k(z, X) beta`` over the training (or inducing) inputs X, which
    ``gp.moment_inputs()`` gives, with z = [augmented x at gp_inputs; u].
    """
    data = gp.moment_inputs()
    X, beta, log_hyp = data["X"], data["beta"], data["log_hyp"]
    D = X.shape[1]
    x = ca.SX.sym("x", scenario.Dx)
    u = ca.SX.sym("u", scenario.U)
    xa = ca.vertcat(x, *[f(x[i]) for i in scenario.angles for f in (ca.sin, ca.cos)])
    z = ca.vertcat(xa[list(scenario.gp_inputs)], u)
    if z.shape[0] != D:
        raise InvalidArgumentError(f"gp: expected a model of {z.shape[0]} inputs for {scenario.name}, got {D}")
    means = [ca.dot(ca.DM(beta[:, a]), se_kernel_column(z, X, log_hyp[a, :D], math.exp(2.0 * log_hyp[a, D])))
             for a in range(scenario.Dx)]
    return ca.Function("mean_step", [x, u], [x + ca.vertcat(*means)], ["x", "u"], ["x_next"])


def gp_linearisation(scenario: Scenario, gp: Any, x_eq: Any, u_eq: Any) -> tuple[np.ndarray, np.ndarray]:
    """The learned model's mean dynamics linearised at (x_eq, u_eq), by CasADi's exact derivatives.

    Parameters
    ----------
    scenario : Scenario (state, angles, gp_inputs)
    gp : a fitted :class:`~pilco_casadi.gp.GPModel` or :class:`~pilco_casadi.gp.SparseGPModel` on the
        scenario's training data (:func:`~pilco_casadi.learning.objective.training_data`)
    x_eq : (Dx,) state; u_eq : (U,) action

    Returns
    -------
    A : (Dx, Dx) ``d x_{t+1} / d x_t``; B : (Dx, U) ``d x_{t+1} / d u_t``, of ``x_{t+1} = x_t + E[f(x_t, u_t)]``
    """
    step = _mean_step(scenario, gp)
    x = ca.SX.sym("x", scenario.Dx)
    u = ca.SX.sym("u", scenario.U)
    nxt = step(x, u)
    jac = ca.Function("mean_step_jacobian", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u)])
    A, B = jac(as_vector("x_eq", x_eq, scenario.Dx), as_vector("u_eq", u_eq, scenario.U))
    return np.asarray(A, dtype=float), np.asarray(B, dtype=float)


def _goal_uncertainty(scenario: Scenario, gp: Any, x_eq: np.ndarray, u_eq: np.ndarray) -> np.ndarray:
    """Latent standard deviation of the model at the goal over its prior standard deviation, per output."""
    xa = augment_states(x_eq[None, :], list(scenario.angles))[0]
    z = np.concatenate([xa[list(scenario.gp_inputs)], u_eq])[None, :]
    _, var = gp.predict(z)
    D = z.shape[1]
    prior = np.exp(2.0 * np.asarray(gp.log_hyp_)[:, D])
    return np.sqrt(var[0] / prior)


def lqr_handover(scenario: Scenario, gp: Any, settings: HandoverSettings) -> Handover | str:
    """The LQR hand-over at the scenario's goal on the learned model, or why there is none.

    The goal is the cost's target state with ``u_eq = 0`` (the upright equilibrium of the built-in scenarios); the
    target's angle entries must agree with its sin/cos entries. The LQR is designed for ``u_eq = 0``: a goal held by a
    non-zero action is not supported.

    Returns
    -------
    Handover, or a one-line reason (str) why none was built: the model does not know the goal, or its
    linearisation cannot be stabilised (:func:`design_handover`).
    """
    x_eq = np.asarray(scenario.cost_target[: scenario.Dx], dtype=float)
    u_eq = np.zeros(scenario.U)
    disagree = _target_angles_disagree(scenario)
    if disagree:
        return disagree
    ratio = _goal_uncertainty(scenario, gp, x_eq, u_eq)
    if not np.all(ratio <= settings.max_goal_uncertainty):
        return (f"the model does not know the goal yet (latent std {float(np.max(ratio)):.2f} of its prior, more "
                f"than {settings.max_goal_uncertainty:g})")
    A, B = gp_linearisation(scenario, gp, x_eq, u_eq)
    return design_handover(scenario, A, B, settings, goal_uncertainty=ratio)


def _target_angles_disagree(scenario: Scenario) -> str | None:
    """Why the cost target's angle entries do not name the goal state (its sin/cos entries say another angle)."""
    t, Dx = scenario.cost_target, scenario.Dx
    for k, i in enumerate(scenario.angles):
        if abs(math.sin(t[i]) - t[Dx + 2 * k]) + abs(math.cos(t[i]) - t[Dx + 2 * k + 1]) > 1e-9:
            return (f"the cost target's angle {scenario.state[i]} = {t[i]:g} disagrees with its sin/cos entries "
                    f"({t[Dx + 2 * k]:g}, {t[Dx + 2 * k + 1]:g}): no goal state to hand over at")
    return None


def design_handover(scenario: Scenario, A: Any, B: Any, settings: HandoverSettings | None = None, *,
                    goal_uncertainty: Any = None) -> Handover | str:
    """The LQR hand-over at the scenario's goal for the discrete linear model ``dx+ = A dx + B du``.

    :func:`lqr_handover` calls it with the learned model's linearisation; a plant's own linearisation
    (:func:`pilco_casadi.analysis.linearise_plant` or ``linearise_fmu``, ``sys_d.A`` and ``sys_d.B``) serves too.

    Parameters
    ----------
    scenario : Scenario (goal, cost weights, u_max)
    A : (Dx, Dx); B : (Dx, U)
    settings : HandoverSettings (region, LQR weights); default ``HandoverSettings(mode="lqr")``
    goal_uncertainty : (Dx,) recorded in the Handover (zeros when not given)

    Returns
    -------
    Handover, or a one-line reason (str) when ``(A, B)`` cannot be stabilised or the action has no effect on it.
    """
    import control as ct  # here: python-control imports matplotlib.pyplot, which the learning loop does not need

    settings = settings or HandoverSettings(mode="lqr")
    A = np.asarray(A, dtype=float).reshape(scenario.Dx, scenario.Dx)
    B = np.asarray(B, dtype=float).reshape(scenario.Dx, scenario.U)
    x_eq = np.asarray(scenario.cost_target[: scenario.Dx], dtype=float)
    Q = quadratic_cost_weights(scenario, x_eq) + settings.lqr_Q_floor * np.eye(scenario.Dx)
    R = settings.lqr_R * np.diag(1.0 / np.asarray(scenario.u_max, dtype=float) ** 2)
    try:
        K, P, _ = ct.dlqr(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:  # not stabilisable, or no solution
        return f"the linearisation at the goal has no LQR solution ({str(exc).splitlines()[0]})"
    K, P = np.asarray(K, dtype=float), np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    spread = np.einsum("ij,ij->i", K, np.linalg.solve(P, K.T).T)  # K_i P^-1 K_i^T per action
    if not np.all(np.isfinite(spread)) or not np.any(spread > 0.0):  # e.g. B = 0 and A stable: K = 0
        return "the LQR gain at the goal is zero or not finite: the linearisation gives the action no effect"
    with np.errstate(divide="ignore"):
        c_sat = float(np.min(np.asarray(scenario.u_max, dtype=float) ** 2 / spread))
    ratio = np.zeros(scenario.Dx) if goal_uncertainty is None else as_vector("goal_uncertainty", goal_uncertainty,
                                                                              scenario.Dx)
    return Handover(x_eq=x_eq, u_eq=np.zeros(scenario.U), K=K, P=P, level=settings.region * c_sat, A=A, B=B,
                    goal_uncertainty=ratio)


def _deviation(x: Any, handover: Handover, angles: list[int] | tuple[int, ...]) -> Any:
    """x - x_eq with the angles' differences wrapped to (-pi, pi] (CasADi expression)."""
    d = x - ca.DM(handover.x_eq)
    parts = [ca.atan2(ca.sin(d[i]), ca.cos(d[i])) if i in angles else d[i] for i in range(d.shape[0])]
    return ca.vertcat(*parts)


def hybrid_policy(policy_fn: ca.Function, handover: Handover, scenario: Scenario, name: str = "policy") -> ca.Function:
    """The searched policy with the LQR hand-over inside its switch region, as one CasADi Function.

    Parameters
    ----------
    policy_fn : casadi.Function ``x`` (Dx, 1) -> ``u`` (U, 1), the searched (squashed) policy
    handover : from :func:`lqr_handover`
    scenario : Scenario (angles, u_max)
    name : name of the Function

    Returns
    -------
    casadi.Function ``x`` (Dx, 1) -> ``u`` (U, 1): inside ``dx^T P dx <= level`` the LQR action clipped to the
    bounds, elsewhere ``policy_fn(x)``. It saves, loads and generates C code as the searched policy does.
    """
    x = ca.MX.sym("x", scenario.Dx)
    d = _deviation(x, handover, list(scenario.angles))
    u_max = ca.DM(np.asarray(scenario.u_max, dtype=float))
    u_lqr = ca.fmin(ca.fmax(ca.DM(handover.u_eq) - ca.mtimes(ca.DM(handover.K), d), -u_max), u_max)
    inside = ca.bilin(ca.DM(handover.P), d, d) <= handover.level
    u = ca.if_else(inside, u_lqr, policy_fn(x))
    return ca.Function(name, [x], [u], ["x"], ["u"])


def executed_policy(policy_fn: ca.Function, scenario: Scenario, gp: Any,
                    settings: HandoverSettings) -> tuple[ca.Function, Handover | str | None]:
    """The policy a learned trial executes, and its hand-over.

    Parameters
    ----------
    policy_fn : casadi.Function ``x`` -> ``u``, the trial's searched (squashed) policy
    scenario : the scenario
    gp : the trial's dynamics model
    settings : the run's hand-over settings

    Returns
    -------
    (casadi.Function, Handover or str or None)
        With ``mode = "off"``: ``policy_fn`` and None. Otherwise the :func:`hybrid_policy` with the
        :func:`lqr_handover` designed on ``gp``, and that hand-over; or, where the model gives none,
        ``policy_fn`` and the reason (str).
    """
    if settings.mode == "off":
        return policy_fn, None
    handover = lqr_handover(scenario, gp, settings)
    if isinstance(handover, str):
        return policy_fn, handover
    return hybrid_policy(policy_fn, handover, scenario), handover


def handover_steps(handover: Handover, scenario: Scenario, observed: np.ndarray) -> int:
    """How many of a trial's steps ran the LQR: observed states t = 0..T-1 inside the switch region."""
    d = np.asarray(observed, dtype=float)[:-1] - handover.x_eq
    for i in scenario.angles:
        d[:, i] = np.arctan2(np.sin(d[:, i]), np.cos(d[:, i]))
    return int(np.sum(np.einsum("ti,ij,tj->t", d, handover.P, d) <= handover.level))
