"""Control-engineering checks of a learned policy with python-control.

A learned PILCO policy is a nonlinear state feedback ``u = pi(x)``. Near the target equilibrium it acts
like a linear gain, so the classical questions apply: is the closed loop stable there, how does the gain
compare with an LQR design on the same linearised plant, and how large a perturbation does the nonlinear
closed loop recover from? This module answers them; every linear system it returns is a
:class:`control.StateSpace`, so all of python-control's tools (``ct.poles``, ``ct.step_response``,
``ct.bode_plot``, ...) work on it.

- :func:`linearise_plant`: ``A = df/dx``, ``B = df/du`` of a symbolic plant model by CasADi's algorithmic
  differentiation (exact to rounding; ``control.linearize`` uses forward differences), discretised exactly
  with a zero-order hold over ``dt``.
- :func:`linearise_fmu`: the same for any model-exchange FMU, from FMI 3 directional derivatives when the
  FMU offers them, else from central differences of the FMU's state derivatives (with an error estimate).
- :func:`lqr_reference`, :func:`linearise_policy`, :func:`closed_loop`: the LQR design, the policy's gain
  ``K_pi = dpi/dx`` at the equilibrium and the closed loop ``dx_{k+1} = (A_d + B_d K_pi) dx_k``.
- :func:`closed_loop_fixed_point`: where the nonlinear closed loop comes to rest (a learned policy need not
  output exactly ``u_eq`` at the target).
- :func:`region_of_attraction`: the largest perturbation the nonlinear closed loop (FMU plant under the
  policy) recovers from, by bisection over random directions.
- :func:`check_run`: all of this for a run folder written by :func:`pilco_casadi.learner.learn`.

Sign convention: every gain here acts as ``u - u_eq = K (x - x_eq)`` (the sign of ``dpi/dx``), so the
closed-loop matrix is ``A_d + B_d K``. python-control's ``dlqr`` returns ``K_ct`` for ``u = -K_ct x``;
:func:`lqr_reference` returns ``-K_ct`` so both gains compare entry by entry.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Sequence
from ctypes import c_double
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import control as ct
import numpy as np
import scipy.linalg

from ._validation import as_matrix, as_vector

__all__ = [
    "FmuJacobianInfo",
    "ClosedLoop",
    "RoaSettings",
    "RegionOfAttraction",
    "CheckSettings",
    "CheckReport",
    "linearise_plant",
    "linearise_fmu",
    "zoh_discretise",
    "lqr_reference",
    "linearise_policy",
    "closed_loop",
    "region_of_attraction",
    "closed_loop_fixed_point",
    "quadratic_cost_weights",
    "check_run",
]


# -- plant linearisation ---------------------------------------------------------------------------
def _positive(name: str, value: Any) -> float:
    v = float(as_vector(name, [value], 1)[0])
    if v <= 0:
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return v


def _resolve_model(model_or_scenario: Any):
    """The PlantModel of a PlantModel, of a Scenario with a built-in FMU (parameters applied), or of a model name."""
    from pilco_casadi.models import MODELS, PlantModel

    from .scenarios import Scenario

    if isinstance(model_or_scenario, PlantModel):
        return model_or_scenario
    if isinstance(model_or_scenario, str):
        if model_or_scenario not in MODELS:
            raise ValueError(
                f"model_or_scenario: expected a model name among {sorted(MODELS)}, got {model_or_scenario!r}"
            )
        return MODELS[model_or_scenario]()
    if isinstance(model_or_scenario, Scenario):
        sc = model_or_scenario
        if sc.fmu not in MODELS:
            raise ValueError(
                f"model_or_scenario: scenario {sc.name!r} runs the FMU file {sc.fmu!r}, not a built-in model; "
                "use linearise_fmu for it"
            )
        model = MODELS[sc.fmu](**dict(sc.parameters))
        if model.state_names != list(sc.state) or model.input_names != list(sc.action):
            raise ValueError(
                f"model_or_scenario: scenario state/action {sc.state}/{sc.action} differ from the model's "
                f"{model.state_names}/{model.input_names}"
            )
        return model
    raise ValueError(
        f"model_or_scenario: expected a PlantModel, a Scenario or a model name, got {type(model_or_scenario).__name__}"
    )


def zoh_discretise(A: Any, B: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    dt : float
        Sampling time (s), > 0.

    Returns
    -------
    Ad : numpy.ndarray, shape (n, n)
        ``expm(A dt)``.
    Bd : numpy.ndarray, shape (n, m)
        ``int_0^dt expm(A s) ds B``.

    Notes
    -----
    Both blocks come from one matrix exponential of the augmented matrix
    ``[[A, B], [0, 0]] dt``, whose upper blocks are ``[Ad, Bd]``.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    A = as_matrix("A", A, n, n)
    B = as_matrix("B", B, n, None)
    h = _positive("dt", dt)
    m = B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n].copy(), E[:n, n:].copy()


def _state_space(
    A: np.ndarray, B: np.ndarray, dt: float, states: Sequence[str], inputs: Sequence[str], name: str
) -> ct.StateSpace:
    n = A.shape[0]
    return ct.ss(A, B, np.eye(n), np.zeros((n, B.shape[1])), dt, states=list(states), inputs=list(inputs),
                 outputs=[f"{s}_out" for s in states], name=name)


def linearise_plant(model_or_scenario: Any, x_eq: Any, u_eq: Any, dt: float) -> tuple[ct.StateSpace, ct.StateSpace]:
    """Linearise a symbolic plant at an operating point and discretise it with a zero-order hold.

    Parameters
    ----------
    model_or_scenario : PlantModel, Scenario or str
        A plant model, a scenario whose ``fmu`` names a built-in model (its ``parameters`` override the
        model's defaults), or a registered model name.
    x_eq : array_like, shape (nx,)
        State of the operating point.
    u_eq : array_like, shape (nu,)
        Input of the operating point.
    dt : float
        Sampling time (s) of the discrete system, > 0.

    Returns
    -------
    sys_c : control.StateSpace
        Continuous time, ``d(dx)/dt = A dx + B du`` with ``A = df/dx``, ``B = df/du`` at the point (CasADi
        algorithmic differentiation), output = the full state (C = I, D = 0); state and input names are
        the model's.
    sys_d : control.StateSpace
        Discrete time with sampling time ``dt``: ``Ad = expm(A dt)``, ``Bd = int_0^dt expm(A s) ds B``
        (exact zero-order hold, :func:`zoh_discretise`).

    Notes
    -----
    The operating point need not be an equilibrium; the linear systems describe deviations from it
    (for a non-equilibrium point the drift ``f(x_eq, u_eq)`` is left out).
    """
    model = _resolve_model(model_or_scenario)
    x = as_vector("x_eq", x_eq, model.nx)
    u = as_vector("u_eq", u_eq, model.nu)
    h = _positive("dt", dt)
    out = model.linearization()(x=x, u=u, p=model.parameter_values)
    A = np.asarray(out["A"], dtype=float).reshape(model.nx, model.nx)
    B = np.asarray(out["B"], dtype=float).reshape(model.nx, model.nu)
    Ad, Bd = zoh_discretise(A, B, h)
    sys_c = _state_space(A, B, 0, model.state_names, model.input_names, f"{model.name}_c")
    sys_d = _state_space(Ad, Bd, h, model.state_names, model.input_names, f"{model.name}_d")
    return sys_c, sys_d


@dataclass(frozen=True)
class FmuJacobianInfo:
    """How :func:`linearise_fmu` obtained A and B.

    Attributes
    ----------
    method : str
        ``"directional"`` (FMI 3 ``fmi3GetDirectionalDerivative``) or ``"central"`` (central differences).
    step : numpy.ndarray or None
        (nx + nu,) step used per perturbed variable (central differences only).
    error : float
        Estimated largest absolute error of any entry of ``[A, B]``: for central differences the
        Richardson estimate ``|J_h - J_2h| / 3`` (the truncation error of step h is O(h^2), so the
        difference to the step-2h estimate is three times it), plus the rounding bound ``eps |f| / h``;
        0.0 for directional derivatives (exact up to rounding).
    f_eq : numpy.ndarray
        (nx,) state derivative of the FMU at the operating point (zero at an equilibrium).
    """

    method: str
    step: np.ndarray | None
    error: float
    f_eq: np.ndarray


def _fmu_provides_directional(path: Path, version: int) -> bool:
    """Whether the model-exchange interface declares directional derivatives (FMI 2 or 3 spelling)."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    me = root.find("ModelExchange")
    if me is None:
        return False
    key = "providesDirectionalDerivatives" if version == 3 else "providesDirectionalDerivative"
    return me.get(key, "false").strip().lower() == "true"


class _FmuDerivatives:
    """State derivatives ``f(x, u)`` of a model-exchange FMU in continuous-time mode.

    Uses an :class:`~pilco_casadi.plant.FMUPlant` for loading, parameters and initialisation, then talks to
    its fmpy instance directly: states are set with ``setContinuousStates`` (the order of the model
    description's ``Derivatives``), inputs with ``setReal``/``setFloat64``.
    """

    def __init__(self, path: Path, state: Sequence[str], action: Sequence[str], dt: float,
                 parameters: dict[str, float] | None, x0: np.ndarray,
                 state_parameters: dict[str, str] | None = None) -> None:
        from .plant import FMUPlant

        self.plant = FMUPlant(path, state, action, dt, parameters, interface="ModelExchange",
                              state_parameters=state_parameters)
        try:
            self.plant.reset(x0)
            md = self.plant.model_description
            self.version = self.plant.fmi_version
            order = [d.variable.derivative.name for d in md.derivatives]
            if sorted(order) != sorted(state):
                raise ValueError(
                    f"state: expected the FMU's continuous states {order} (in any order), got {list(state)}"
                )
            self.perm = np.array([order.index(s) for s in state])  # user index -> FMU index
            self.nx = len(order)
            self.der_vr = [d.variable.valueReference for d in md.derivatives]
            by_name = {v.name: v for v in md.modelVariables}
            self.x_vr = [by_name[s].valueReference for s in state]
            self.u_vr = [by_name[a].valueReference for a in action]
            self.fmu = self.plant._fmu  # the instance FMUPlant loaded and initialised
        except BaseException:
            self.plant.close()
            raise

    def _set(self, x: np.ndarray, u: np.ndarray) -> None:
        xs = np.empty(self.nx)
        xs[self.perm] = x
        buf = (c_double * self.nx)(*xs)
        self.fmu.setContinuousStates(buf, self.nx)
        if self.version == 2:
            self.fmu.setReal(self.u_vr, [float(v) for v in u])
        else:
            self.fmu.setFloat64(self.u_vr, [float(v) for v in u])

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._set(x, u)
        buf = (c_double * self.nx)()
        if self.version == 2:
            self.fmu.getDerivatives(buf, self.nx)
        else:
            self.fmu.getContinuousStateDerivatives(buf, self.nx)
        return np.array(buf[:], dtype=float)[self.perm]

    def directional(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(nx, nx + nu) Jacobian of f in (x, u), one directional derivative per column."""
        self._set(x, u)
        knowns = self.x_vr + self.u_vr
        unknowns = [self.der_vr[i] for i in self.perm]
        cols = []
        for j in range(len(knowns)):
            seed = [0.0] * len(knowns)
            seed[j] = 1.0
            cols.append(self.fmu.getDirectionalDerivative(unknowns, knowns, seed))
        return np.array(cols, dtype=float).T

    def close(self) -> None:
        self.plant.close()


def linearise_fmu(
    path: str | Path,
    state: Sequence[str],
    action: Sequence[str],
    x_eq: Any,
    u_eq: Any,
    dt: float,
    *,
    parameters: dict[str, float] | None = None,
    state_parameters: dict[str, str] | None = None,
    method: str = "auto",
    step: float = 1e-5,
) -> tuple[ct.StateSpace, ct.StateSpace, FmuJacobianInfo]:
    """Linearise a model-exchange FMU at an operating point and discretise it with a zero-order hold.

    Parameters
    ----------
    path : str or Path
        A model-exchange FMU (FMI 2.0 or 3.0) whose continuous states are exactly ``state``.
    state : sequence of str
        State variable names (Dx), the order of the returned systems.
    action : sequence of str
        Input variable names (U).
    x_eq : array_like, shape (Dx,)
    u_eq : array_like, shape (U,)
    dt : float
        Sampling time (s), > 0.
    parameters : dict of str to float, optional
        FMU parameter values set before initialisation.
    state_parameters : dict of str to str, optional
        For FMUs whose states cannot be set before initialisation: state name -> the parameter the FMU
        copies into it (as in :class:`~pilco_casadi.plant.FMUPlant`). Only the initialisation uses it; the
        linearisation point is then set through ``setContinuousStates``.
    method : {"auto", "directional", "central"}
        "auto" takes FMI 3 directional derivatives when the FMU declares
        ``providesDirectionalDerivatives``, else central differences.
    step : float
        Relative step of the central differences: variable i is perturbed by
        ``h_i = step * max(1, |z_i|)``. With f smooth, the truncation error is O(h^2) and the rounding error
        O(eps / h); 1e-5 balances them for values of order one (errors near 1e-10).

    Returns
    -------
    sys_c : control.StateSpace
        Continuous time ``d(dx)/dt = A dx + B du``, output the state.
    sys_d : control.StateSpace
        Exact zero-order-hold discretisation with sampling time ``dt``.
    info : FmuJacobianInfo
        The method, the steps and the estimated error of A and B.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path: no FMU file at {path}")
    state, action = list(state), list(action)
    x = as_vector("x_eq", x_eq, len(state))
    u = as_vector("u_eq", u_eq, len(action))
    h = _positive("dt", dt)
    rel = _positive("step", step)
    if method not in ("auto", "directional", "central"):
        raise ValueError(f"method: expected 'auto', 'directional' or 'central', got {method!r}")
    ev = _FmuDerivatives(path, state, action, h, parameters, x, state_parameters)
    try:
        offers = ev.version == 3 and _fmu_provides_directional(path, 3)
        if method == "directional" and not offers:
            raise ValueError(f"method: {path.name} offers no FMI 3 directional derivatives; use 'central'")
        use_dir = method == "directional" or (method == "auto" and offers)
        f0 = ev.f(x, u)
        n, m = len(state), len(action)
        if use_dir:
            J = ev.directional(x, u)
            info = FmuJacobianInfo("directional", None, 0.0, f0)
        else:
            z0 = np.concatenate([x, u])
            hs = rel * np.maximum(1.0, np.abs(z0))

            def central(scale: float) -> np.ndarray:
                cols = []
                for j in range(n + m):
                    zp, zm = z0.copy(), z0.copy()
                    zp[j] += scale * hs[j]
                    zm[j] -= scale * hs[j]
                    width = zp[j] - zm[j]  # the step as represented in floating point
                    cols.append((ev.f(zp[:n], zp[n:]) - ev.f(zm[:n], zm[n:])) / width)
                return np.array(cols).T

            J = central(1.0)
            J2 = central(2.0)
            fscale = max(1.0, float(np.max(np.abs(f0))))
            err = float(np.max(np.abs(J - J2))) / 3.0 + np.finfo(float).eps * fscale / float(np.min(hs))
            info = FmuJacobianInfo("central", hs, err, f0)
    finally:
        ev.close()
    A, B = J[:, :n], J[:, n:]
    Ad, Bd = zoh_discretise(A, B, h)
    stem = path.stem
    sys_c = _state_space(A, B, 0, state, action, f"{stem}_c")
    sys_d = _state_space(Ad, Bd, h, state, action, f"{stem}_d")
    return sys_c, sys_d, info


# -- LQR and the policy's linear part ------------------------------------------------------------------
def lqr_reference(sys_d: ct.StateSpace, Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete-time LQR design on a linearised plant, with ``control.dlqr``.

    Parameters
    ----------
    sys_d : control.StateSpace
        Discrete-time system (``dt > 0``) with n states and m inputs.
    Q : array_like, shape (n, n)
        State weight, symmetric positive semi-definite.
    R : array_like, shape (m, m)
        Input weight, symmetric positive definite.

    Returns
    -------
    K : numpy.ndarray, shape (m, n)
        Gain in this module's convention ``du = K dx`` (python-control's gain with the sign flipped).
    S : numpy.ndarray, shape (n, n)
        Solution of the discrete algebraic Riccati equation
        ``S = A^T S A - A^T S B (R + B^T S B)^{-1} B^T S A + Q``.
    poles : numpy.ndarray, shape (n,)
        Eigenvalues of ``A + B K``.
    """
    if not isinstance(sys_d, ct.StateSpace) or not ct.isdtime(sys_d, strict=True):
        raise ValueError(f"sys_d: expected a discrete-time control.StateSpace, got {sys_d!r}")
    n, m = sys_d.nstates, sys_d.ninputs
    from ._validation import as_covariance

    Qm = as_covariance("Q", Q, n)
    Rm = as_covariance("R", R, m)
    if np.linalg.eigvalsh(Rm)[0] <= 0:
        raise ValueError(f"R: expected a positive definite ({m}, {m}) matrix, got eigenvalues {np.linalg.eigvalsh(Rm)}")
    K_ct, S, E = ct.dlqr(sys_d.A, sys_d.B, Qm, Rm)
    S = np.asarray(S, dtype=float)
    return -np.asarray(K_ct, dtype=float), 0.5 * (S + S.T), np.asarray(E, dtype=complex)


def linearise_policy(policy_fn: ca.Function, x_eq: Any) -> np.ndarray:
    """Gain of a policy Function at a state, by algorithmic differentiation.

    Parameters
    ----------
    policy_fn : casadi.Function
        One input (Dx, 1) (the state) and one output (U, 1) (the action), e.g. a loaded ``policy.casadi``.
    x_eq : array_like, shape (Dx,)
        State at which to differentiate.

    Returns
    -------
    numpy.ndarray, shape (U, Dx)
        ``K_pi = dpi/dx (x_eq)``, from ``casadi.jacobian`` of the Function's expression.
    """
    Dx, U = _policy_dims(policy_fn)
    x = as_vector("x_eq", x_eq, Dx)
    sym = ca.SX.sym("x", Dx) if policy_fn.is_a("SXFunction") else ca.MX.sym("x", Dx)
    jac = ca.Function("policy_jacobian", [sym], [ca.jacobian(policy_fn(sym), sym)], ["x"], ["K"])
    return np.asarray(jac(x), dtype=float).reshape(U, Dx)


def _policy_dims(policy_fn: Any) -> tuple[int, int]:
    if not isinstance(policy_fn, ca.Function):
        raise ValueError(f"policy_fn: expected a casadi.Function x (Dx, 1) -> u (U, 1), got {type(policy_fn).__name__}")
    if policy_fn.n_in() != 1 or policy_fn.n_out() != 1:
        raise ValueError(
            f"policy_fn: expected one input and one output, got {policy_fn.n_in()} inputs and "
            f"{policy_fn.n_out()} outputs"
        )
    si, so = policy_fn.size_in(0), policy_fn.size_out(0)
    if si[1] != 1 or so[1] != 1:
        raise ValueError(f"policy_fn: expected column input (Dx, 1) and output (U, 1), got {si} and {so}")
    return int(si[0]), int(so[0])


@dataclass
class ClosedLoop:
    """The linearised closed loop ``dx_{k+1} = (A_d + B_d K_pi) dx_k + B_d w_k``.

    Attributes
    ----------
    sys : control.StateSpace
        Discrete time, states = the plant's, input ``w`` = an additive action disturbance (U), output the
        state.
    poles : numpy.ndarray, shape (Dx,)
        Eigenvalues of ``A_d + B_d K_pi``.
    spectral_radius : float
        ``max |poles|``.
    stable : bool
        ``spectral_radius < 1`` (asymptotic stability of the linearisation, hence local exponential
        stability of the nonlinear sampled loop at the equilibrium).
    x_eq, u_eq : numpy.ndarray
        The operating point, shapes (Dx,) and (U,).
    """

    sys: ct.StateSpace
    poles: np.ndarray
    spectral_radius: float
    stable: bool
    x_eq: np.ndarray
    u_eq: np.ndarray


def closed_loop(sys_d: ct.StateSpace, K_pi: Any, x_eq: Any, u_eq: Any) -> ClosedLoop:
    """Close the linearised discrete plant with a linear gain.

    Parameters
    ----------
    sys_d : control.StateSpace
        Discrete-time plant linearisation (n states, m inputs), e.g. from :func:`linearise_plant`.
    K_pi : array_like, shape (m, n)
        Gain with ``du = K_pi dx`` (e.g. :func:`linearise_policy`).
    x_eq : array_like, shape (n,)
    u_eq : array_like, shape (m,)
        Operating point (kept in the result; the system is in deviations from it).

    Returns
    -------
    ClosedLoop
        System, poles, spectral radius and the stability flag.
    """
    if not isinstance(sys_d, ct.StateSpace) or not ct.isdtime(sys_d, strict=True):
        raise ValueError(f"sys_d: expected a discrete-time control.StateSpace, got {sys_d!r}")
    n, m = sys_d.nstates, sys_d.ninputs
    K = as_matrix("K_pi", K_pi, m, n)
    x = as_vector("x_eq", x_eq, n)
    u = as_vector("u_eq", u_eq, m)
    Acl = np.asarray(sys_d.A) + np.asarray(sys_d.B) @ K
    sys = ct.ss(Acl, sys_d.B, np.eye(n), np.zeros((n, m)), sys_d.dt, states=list(sys_d.state_labels),
                inputs=[f"w_{s}" for s in sys_d.input_labels], outputs=list(sys_d.output_labels), name="closed_loop")
    poles = np.linalg.eigvals(Acl)
    rho = float(np.max(np.abs(poles)))
    return ClosedLoop(sys, poles, rho, bool(rho < 1.0), x, u)


# -- region of attraction ------------------------------------------------------------------------------
@dataclass
class RoaSettings:
    """Settings of :func:`region_of_attraction`.

    Attributes
    ----------
    directions : int
        Number of random perturbation directions (uniform on the unit sphere in scaled coordinates).
    r_max : float
        Largest scale tried (units of ``scale``); the result is capped there.
    bisections : int
        Bisection steps; the bracket shrinks to ``r_max / 2**bisections``.
    budget_s : float
        Simulated time the closed loop has to return (s).
    hold_s : float
        The state must stay within the tolerance for the last ``hold_s`` seconds of the budget.
    tol : float
        Tolerance on ``max_i |x_i - x_eq_i| / scale_i`` (angle differences wrapped into (-pi, pi]).
    """

    directions: int = 12
    r_max: float = 8.0
    bisections: int = 6
    budget_s: float = 5.0
    hold_s: float = 1.0
    tol: float = 0.1

    def __post_init__(self) -> None:
        for name in ("directions", "bisections"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("r_max", "budget_s", "tol"):
            _positive(name, getattr(self, name))
        if not 0 <= self.hold_s <= self.budget_s:
            raise ValueError(f"hold_s: expected a value in [0, budget_s = {self.budget_s}], got {self.hold_s!r}")


@dataclass
class RegionOfAttraction:
    """Result of :func:`region_of_attraction`.

    Attributes
    ----------
    radius : float
        Largest scale r found (units of ``scale``) at which every tested direction returned.
    failed_at : float or None
        Smallest scale found at which some direction did not return (None when ``radius == r_max``).
    capped : bool
        True when every direction returned at ``r_max``.
    directions : numpy.ndarray, shape (k, Dx)
        The unit directions tested (scaled coordinates).
    scale : numpy.ndarray, shape (Dx,)
        The per-state units.
    rollouts : int
        Number of closed-loop simulations run.
    settings : RoaSettings
    """

    radius: float
    failed_at: float | None
    capped: bool
    directions: np.ndarray
    scale: np.ndarray
    rollouts: int
    settings: RoaSettings


def _deviation(states: np.ndarray, x_eq: np.ndarray, scale: np.ndarray, angles: Sequence[int]) -> np.ndarray:
    d = states - x_eq
    for i in angles:
        d[:, i] = np.angle(np.exp(1j * d[:, i]))  # wrap into (-pi, pi]
    return np.max(np.abs(d) / scale, axis=1)


def region_of_attraction(
    plant: Any,
    policy_fn: ca.Function,
    x_eq: Any,
    scale: Any,
    rng: np.random.Generator,
    settings: RoaSettings | None = None,
    *,
    angles: Sequence[int] = (),
) -> RegionOfAttraction:
    """Largest perturbation of the equilibrium that the nonlinear closed loop recovers from.

    Method: draw ``settings.directions`` unit vectors d_j (normalised standard normal samples from
    ``rng``) in scaled coordinates; the perturbed start state at scale r is ``x_eq + r * scale * d_j``.
    Scale r *returns* when, for every direction, the nonlinear closed loop (the FMU plant under
    ``policy_fn``, zero-order hold) simulated for ``budget_s`` seconds keeps
    ``max_i |x_i - x_eq_i| / scale_i <= tol`` (angles wrapped) during the last ``hold_s`` seconds.
    ``r_max`` is tried first; if it returns, the result is capped there. Otherwise the bracket
    [0, r_max] is bisected ``bisections`` times, keeping the largest returning and the smallest failing
    scale. This is a sampled estimate along a finite set of directions, not a certificate: the true region
    need not be star-shaped, and an untested direction may fail at a smaller r.

    Parameters
    ----------
    plant : FMUPlant
        The plant (its ``dt`` and action bounds apply).
    policy_fn : casadi.Function
        ``x`` (Dx, 1) -> ``u`` (U, 1).
    x_eq : array_like, shape (Dx,)
        The target equilibrium.
    scale : array_like, shape (Dx,)
        Positive unit of each state in which r is measured (e.g. 1 rad, 1 rad/s, 1 m).
    rng : numpy.random.Generator
        Source of the directions.
    settings : RoaSettings, optional
    angles : sequence of int
        State indices that are angles (their deviation is wrapped).

    Returns
    -------
    RegionOfAttraction
    """
    from .plant import FMUPlant, PlantError

    if not isinstance(plant, FMUPlant):
        raise ValueError(f"plant: expected an FMUPlant, got {type(plant).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    settings = settings or RoaSettings()
    Dx, U = _policy_dims(policy_fn)
    if Dx != plant.n_states or U != plant.n_actions:
        raise ValueError(
            f"policy_fn: expected ({plant.n_states}, 1) -> ({plant.n_actions}, 1), got ({Dx}, 1) -> ({U}, 1)"
        )
    x0 = as_vector("x_eq", x_eq, Dx)
    sc = as_vector("scale", scale, Dx)
    if np.any(sc <= 0):
        raise ValueError(f"scale: expected positive units, got {sc}")
    g = rng.standard_normal((settings.directions, Dx))
    dirs = g / np.linalg.norm(g, axis=1, keepdims=True)
    steps = int(round(settings.budget_s / plant.dt))
    hold = max(1, int(round(settings.hold_s / plant.dt)) + 1)
    count = 0

    def policy(x: np.ndarray) -> np.ndarray:
        return np.asarray(policy_fn(x), dtype=float).reshape(-1)

    def returns(r: float) -> bool:
        nonlocal count
        for d in dirs:
            count += 1
            try:
                tr = plant.rollout(policy, x0 + r * sc * d, steps)
            except PlantError:
                return False
            if tr.failed is not None or tr.n_steps < steps:
                return False
            if np.any(_deviation(tr.states[-hold:], x0, sc, angles) > settings.tol):
                return False
        return True

    r_hi = settings.r_max
    if returns(r_hi):
        return RegionOfAttraction(r_hi, None, True, dirs, sc, count, settings)
    r_lo = 0.0
    for _ in range(settings.bisections):
        mid = 0.5 * (r_lo + r_hi)
        if returns(mid):
            r_lo = mid
        else:
            r_hi = mid
    return RegionOfAttraction(r_lo, r_hi, False, dirs, sc, count, settings)


def closed_loop_fixed_point(
    model_or_scenario: Any, policy_fn: ca.Function, x_guess: Any, *, tol: float = 1e-9, max_iter: int = 50
) -> np.ndarray:
    """Equilibrium of the nonlinear closed loop, ``f(x*, pi(x*)) = 0``, by Newton's method.

    A learned policy need not output exactly ``u_eq`` at the target, so the closed loop rests at a nearby
    state ``x*``. It is also the fixed point of the sampled loop with zero-order hold (a constant input
    ``pi(x*)`` keeps ``x*`` at rest).

    Parameters
    ----------
    model_or_scenario : PlantModel, Scenario or str
        As in :func:`linearise_plant`.
    policy_fn : casadi.Function
        ``x`` (Dx, 1) -> ``u`` (U, 1).
    x_guess : array_like, shape (Dx,)
        Start of the iteration (e.g. the target equilibrium).
    tol : float
        Stop when ``max |f(x, pi(x))| <= tol`` (units of the state derivatives). Evaluating f and the policy
        near the upright carries rounding errors of about 1e-12, so much smaller values cannot be met.
    max_iter : int
        Iteration cap.

    Returns
    -------
    numpy.ndarray, shape (Dx,)
        ``x*``; the Jacobian of the iteration is ``A + B K_pi`` (AD), solved, not inverted.

    Raises
    ------
    RuntimeError
        If Newton's method does not reach ``tol`` within ``max_iter`` steps or meets a singular Jacobian.
    """
    model = _resolve_model(model_or_scenario)
    Dx, U = _policy_dims(policy_fn)
    if (Dx, U) != (model.nx, model.nu):
        raise ValueError(f"policy_fn: expected ({model.nx}, 1) -> ({model.nu}, 1), got ({Dx}, 1) -> ({U}, 1)")
    x = as_vector("x_guess", x_guess, Dx).copy()
    tol = _positive("tol", tol)
    sym = ca.SX.sym("x", Dx) if policy_fn.is_a("SXFunction") else ca.MX.sym("x", Dx)
    g = model.ode_nominal()(sym, policy_fn(sym))
    fun = ca.Function("closed_loop_rhs", [sym], [g, ca.jacobian(g, sym)], ["x"], ["g", "J"])
    for _ in range(int(max_iter)):
        gv, Jv = (np.asarray(v, dtype=float) for v in fun(x))
        gv = gv.reshape(-1)
        if float(np.max(np.abs(gv))) <= tol:
            return x
        try:
            x = x - np.linalg.solve(Jv.reshape(Dx, Dx), gv)
        except np.linalg.LinAlgError as exc:
            raise RuntimeError(f"closed-loop fixed point: singular Jacobian at x = {x}") from exc
    gv = np.asarray(fun(x)[0], dtype=float).reshape(-1)
    if float(np.max(np.abs(gv))) <= tol:
        return x
    raise RuntimeError(
        f"closed-loop fixed point: no convergence in {max_iter} Newton steps (|f| = {np.max(np.abs(gv)):.3g})"
    )


# -- a run folder ---------------------------------------------------------------------------------------
def quadratic_cost_weights(scenario: Any, x_eq: Any) -> np.ndarray:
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
        A folder written by :func:`pilco_casadi.learner.learn`, holding ``summary.json`` (its
        ``scenario`` names a built-in scenario) and ``policy.casadi``.
    settings : CheckSettings, optional
    scenario : Scenario or str, optional
        The run's scenario, or a name or TOML path for :func:`~pilco_casadi.scenarios.get_scenario`; by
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
    ValueError
        If the scenario is unknown, the policy does not fit it, or the target is not an equilibrium.
    """
    from .export import load_policy
    from .learner import open_plant
    from .scenarios import get_scenario

    settings = settings or CheckSettings()
    run = Path(run_dir)
    summary_path = run / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"run_dir: no summary.json in {run}")
    summary = json.loads(summary_path.read_text())
    from .scenarios import Scenario

    if scenario is None:
        scenario = get_scenario(str(summary["scenario"]))
    elif not isinstance(scenario, Scenario):
        scenario = get_scenario(str(scenario))
    policy_fn = load_policy(run / "policy.casadi")
    Dx, U = _policy_dims(policy_fn)
    if (Dx, U) != (scenario.Dx, scenario.U):
        raise ValueError(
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
        raise ValueError(f"x_eq: the target state {x_eq} with u = 0 is not an equilibrium: f = {f_eq}")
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
