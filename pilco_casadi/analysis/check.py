"""All checks of a learning run's policy at its target: linearised plant and policy, LQR reference, closed-loop
poles, rest state and region of attraction (:func:`check_run`)."""


from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from pilco_casadi._util.files import read_verified
from pilco_casadi._util.validation import as_vector
from pilco_casadi.analysis.linear import (
    ClosedLoop,
    _resolve_model,
    closed_loop,
    linearise_fmu,
    linearise_plant,
    linearise_policy,
    lqr_reference,
)
from pilco_casadi.analysis.roa import RegionOfAttraction, RoaSettings, closed_loop_fixed_point, region_of_attraction
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.handover import quadratic_cost_weights
from pilco_casadi.moments.horizon import controller_dims

__all__ = ["CheckSettings", "CheckReport", "quadratic_cost_weights", "check_run", "read_summary"]


# -- a run folder ---------------------------------------------------------------------------------------
def read_summary(run_dir: str | Path, keys: Sequence[str] = ("scenario",)) -> dict[str, Any]:
    """A run's ``summary.json``, verified against the run's manifest before it is parsed.

    Parameters
    ----------
    run_dir : a folder written by :func:`pilco_casadi.learning.learn`
    keys : the keys the caller needs (``scenario``, ``state_names``, ...), refused when missing

    Returns
    -------
    dict

    Raises
    ------
    FileNotFoundError
        If the folder has no ``summary.json``.
    IntegrityError
        If the file differs from its entry in the run's ``manifest.json``.
    InvalidArgumentError
        If it is not strict JSON or misses one of the keys above.
    """
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"run_dir: no summary.json in {Path(run_dir)}")
    raw = read_verified(path)

    def refuse(constant: str) -> None:
        raise ValueError(f"non-standard JSON constant {constant}")

    try:
        summary = json.loads(raw, parse_constant=refuse)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidArgumentError(f"{path}: expected a run summary in strict JSON, got: {exc}") from exc
    if not isinstance(summary, dict):
        raise InvalidArgumentError(f"{path}: expected a JSON object, got {type(summary).__name__}")
    for key in keys:
        if key not in summary:
            raise InvalidArgumentError(f"{path}: missing key {key!r}")
    return summary


@dataclass
class CheckSettings:
    """Settings of :func:`check_run`.

    Attributes
    ----------
    lqr_R : float
        The LQR input weight is ``R = lqr_R * diag(u_max)^-2`` (a full-scale action costs ``lqr_R``);
        the state weight is :func:`quadratic_cost_weights` of the scenario's saturating cost, plus
        ``lqr_Q_floor * I`` so that every state is weighted.
    lqr_Q_floor : float
    roa : bool
        Estimate the region of attraction (simulations of the FMU plant; the slow part).
    roa_scale : sequence of float or None
        Per-state units of the perturbation; None means 1 in each state's unit (1 rad, 1 rad/s, 1 m, 1 m/s).
    roa_settings : RoaSettings
    seed : int
        Seed of the Generator drawing the perturbation directions.
    """

    lqr_R: float = 1.0
    lqr_Q_floor: float = 1e-3
    roa: bool = True
    roa_scale: Sequence[float] | None = None
    roa_settings: RoaSettings = field(default_factory=RoaSettings)
    seed: int = 0


@dataclass
class CheckReport:
    """Outcome of :func:`check_run`; ``str(report)`` is the text report.

    Attributes
    ----------
    scenario : str
    state_names, action_names : list of str
    x_eq : numpy.ndarray, shape (Dx,)
        The target equilibrium; ``u_eq`` (U,) its input (zero).
    f_eq : numpy.ndarray, shape (Dx,)
        Plant right-hand side at the equilibrium (checked to vanish).
    policy_offset : numpy.ndarray, shape (U,)
        ``pi(x_eq) - u_eq``: the action the policy applies at the target.
    sys_c, sys_d : control.StateSpace
        Linearised plant, continuous and discrete (dt of the scenario).
    policy_gain : numpy.ndarray, shape (U, Dx)
        ``K_pi = dpi/dx`` at the equilibrium.
    closed : ClosedLoop
        Linearised closed loop under the policy.
    lqr_gain : numpy.ndarray, shape (U, Dx)
        LQR gain (same convention ``du = K dx``); ``lqr_S`` the Riccati solution, ``lqr_poles`` the LQR
        closed-loop poles; ``Q``, ``R`` the weights used.
    roa : RegionOfAttraction or None
    fixed_point : numpy.ndarray or None
        (Dx,) rest state ``x*`` of the nonlinear closed loop near the target (:func:`closed_loop_fixed_point`);
        None when the plant is a third-party FMU (no symbolic model) or Newton's method failed.
    fixed_point_closed : ClosedLoop or None
        The closed loop linearised at ``(x*, pi(x*))`` instead of ``(x_eq, u_eq)``.
    linearisation : str
        ``"casadi"`` (symbolic model) or the :class:`FmuJacobianInfo` method for a third-party FMU.
    """

    scenario: str
    state_names: list[str]
    action_names: list[str]
    x_eq: np.ndarray
    u_eq: np.ndarray
    f_eq: np.ndarray
    policy_offset: np.ndarray
    sys_c: ct.StateSpace
    sys_d: ct.StateSpace
    policy_gain: np.ndarray
    closed: ClosedLoop
    lqr_gain: np.ndarray
    lqr_S: np.ndarray
    lqr_poles: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    roa: RegionOfAttraction | None
    fixed_point: np.ndarray | None = None
    fixed_point_closed: ClosedLoop | None = None
    linearisation: str = "casadi"

    @property
    def poles(self) -> np.ndarray:
        """(Dx,) closed-loop poles under the policy."""
        return self.closed.poles

    @property
    def spectral_radius(self) -> float:
        """Spectral radius of the closed loop under the policy."""
        return self.closed.spectral_radius

    @property
    def stable(self) -> bool:
        """Whether the linearised closed loop under the policy is asymptotically stable."""
        return self.closed.stable

    def __str__(self) -> str:
        def vec(v: np.ndarray) -> str:
            return "[" + ", ".join(f"{float(a):+.4g}" for a in np.ravel(v)) + "]"

        def zs(z: np.ndarray) -> str:
            ordered = sorted(z, key=lambda c: -abs(c))
            return ", ".join(f"{c.real:+.4f}{c.imag:+.4f}j (|z| {abs(c):.4f})" for c in ordered)

        lqr_rho = float(np.max(np.abs(self.lqr_poles)))
        lines = [
            f"check of the learned policy: scenario {self.scenario}, dt = {self.sys_d.dt:g} s",
            f"  equilibrium x_eq = {vec(self.x_eq)} ({', '.join(self.state_names)}), u_eq = {vec(self.u_eq)}",
            f"  |f(x_eq, u_eq)| = {float(np.max(np.abs(self.f_eq))):.2e}; "
            f"policy action at x_eq: {vec(self.policy_offset)}",
            f"  plant A (continuous) = {np.array2string(np.asarray(self.sys_c.A), precision=4)}".replace("\n", " "),
            f"  open-loop poles (discrete): {zs(np.linalg.eigvals(np.asarray(self.sys_d.A)))}",
            f"  policy gain K_pi = dpi/dx: {np.array2string(self.policy_gain, precision=4)}".replace("\n", " "),
            f"  closed-loop poles: {zs(self.poles)}",
            f"  spectral radius {self.spectral_radius:.4f}: {'STABLE' if self.stable else 'NOT STABLE'} (linearised)",
            f"  LQR gain (Q from the cost, R = {np.array2string(self.R, precision=4)}): "
            f"{np.array2string(self.lqr_gain, precision=4)}".replace("\n", " "),
            f"  LQR poles: {zs(self.lqr_poles)} (spectral radius {lqr_rho:.4f})",
        ]
        lines.insert(3, f"  plant linearisation: {self.linearisation}")
        if self.fixed_point is not None and self.fixed_point_closed is not None:
            lines.append(
                f"  closed-loop rest state x* = {vec(self.fixed_point)} (|x* - x_eq| = "
                f"{float(np.max(np.abs(self.fixed_point - self.x_eq))):.3g}); spectral radius there "
                f"{self.fixed_point_closed.spectral_radius:.4f}"
            )
        if self.roa is None:
            lines.append("  region of attraction: not estimated")
        else:
            ro = self.roa
            s = ro.settings
            bound = f"at least r = {ro.radius:g} (capped at r_max)" if ro.capped else (
                f"r = {ro.radius:.4g} (fails at {ro.failed_at:.4g})")
            lines.append(
                f"  region of attraction: {bound} in units of {vec(ro.scale)}, {len(ro.directions)} random "
                f"directions, return within {s.tol:g} units for the last {s.hold_s:g} s of {s.budget_s:g} s "
                f"({ro.rollouts} simulations)"
            )
        return "\n".join(lines)


def check_run(run_dir: str | Path, settings: CheckSettings | None = None, scenario: Any = None) -> CheckReport:
    """Linear and nonlinear checks of the policy of a learning run.

    Parameters
    ----------
    run_dir : str or Path
        A folder written by :func:`pilco_casadi.learning.learner.learn`, holding ``summary.json`` (its
        ``scenario`` names a built-in scenario) and ``policy.casadi``.
    settings : CheckSettings, optional
    scenario : Scenario or str, optional
        The run's scenario, or a name or TOML path for :func:`~pilco_casadi.learning.scenarios.get_scenario`; by
        default the name in ``summary.json`` (enough for the built-in scenarios; a scenario from a TOML file
        or built in Python must be passed). A scenario whose ``fmu`` is a file is linearised with
        :func:`linearise_fmu`.

    Returns
    -------
    CheckReport
        Equilibrium (the target state of the cost, ``u = 0``; checked to satisfy ``f(x_eq, u_eq) = 0``),
        linearised plant, policy gain, closed loop, LQR reference and (optionally) the region of
        attraction.

    Raises
    ------
    FileNotFoundError
        If the summary or the policy is missing.
    IntegrityError
        If the summary or the policy differs from its entry in the run's ``manifest.json`` (checked before
        either is parsed: a damaged policy file must not reach CasADi's deserialiser).
    ValueError
        If the scenario is unknown, the policy does not fit it, or the target is not an equilibrium.
    """
    from pilco_casadi.learning.runs import load_policy
    from pilco_casadi.learning.scenarios import get_scenario, open_plant

    settings = settings or CheckSettings()
    run = Path(run_dir)
    summary = read_summary(run)
    from pilco_casadi.learning.scenarios import Scenario

    if scenario is None:
        scenario = get_scenario(str(summary["scenario"]))
    elif not isinstance(scenario, Scenario):
        scenario = get_scenario(str(scenario))
    policy_fn = load_policy(run / "policy.casadi")
    Dx, U = controller_dims(policy_fn)
    if (Dx, U) != (scenario.Dx, scenario.U):
        raise InvalidArgumentError(
            f"policy: expected ({scenario.Dx}, 1) -> ({scenario.U}, 1) for {scenario.name}, got ({Dx}, 1) -> ({U}, 1)"
        )
    x_eq = np.asarray(scenario.cost_target[: scenario.Dx], dtype=float)
    u_eq = np.zeros(scenario.U)
    from pilco_casadi.models import MODELS

    symbolic = scenario.fmu in MODELS
    if symbolic:
        f_eq = _resolve_model(scenario).rhs(x_eq, u_eq)
        sys_c, sys_d = linearise_plant(scenario, x_eq, u_eq, scenario.dt)
        how = "casadi"
    else:
        sys_c, sys_d, info = linearise_fmu(scenario.fmu, scenario.state, scenario.action, x_eq, u_eq, scenario.dt,
                                           parameters=scenario.parameters or None,
                                           state_parameters=scenario.state_parameters or None)
        f_eq = info.f_eq
        detail = f" differences (error <= {info.error:.1e})" if info.method == "central" else " derivatives"
        how = f"FMU, {info.method}{detail}"
    # rounding of f at the target: sin(pi) ~ 1e-16 times gains of order 10-100
    if float(np.max(np.abs(f_eq))) > 1e-9:
        raise InvalidArgumentError(f"x_eq: the target state {x_eq} with u = 0 is not an equilibrium: f = {f_eq}")
    K_pi = linearise_policy(policy_fn, x_eq)
    cl = closed_loop(sys_d, K_pi, x_eq, u_eq)
    fixed, fixed_cl = None, None
    if symbolic:
        try:
            fixed = closed_loop_fixed_point(scenario, policy_fn, x_eq)
            u_fixed = np.asarray(policy_fn(fixed), dtype=float).reshape(-1)
            fixed_cl = closed_loop(linearise_plant(scenario, fixed, u_fixed, scenario.dt)[1],
                                   linearise_policy(policy_fn, fixed), fixed, u_fixed)
        except RuntimeError:
            fixed, fixed_cl = None, None
    Q = quadratic_cost_weights(scenario, x_eq) + settings.lqr_Q_floor * np.eye(scenario.Dx)
    R = settings.lqr_R * np.diag(1.0 / scenario.u_max**2)
    K_lqr, S, lqr_poles = lqr_reference(sys_d, Q, R)
    offset = np.asarray(policy_fn(x_eq), dtype=float).reshape(-1) - u_eq
    roa = None
    if settings.roa:
        scale = (np.ones(scenario.Dx) if settings.roa_scale is None
                 else as_vector("roa_scale", settings.roa_scale, scenario.Dx))
        with open_plant(scenario) as plant:
            roa = region_of_attraction(plant, policy_fn, x_eq, scale, np.random.default_rng(settings.seed),
                                       settings.roa_settings, angles=scenario.angles)
    return CheckReport(
        scenario=scenario.name, state_names=list(scenario.state), action_names=list(scenario.action), x_eq=x_eq,
        u_eq=u_eq, f_eq=f_eq, policy_offset=offset, sys_c=sys_c, sys_d=sys_d, policy_gain=K_pi, closed=cl,
        lqr_gain=K_lqr, lqr_S=S, lqr_poles=lqr_poles, Q=Q, R=R, roa=roa, fixed_point=fixed,
        fixed_point_closed=fixed_cl, linearisation=how,
    )
