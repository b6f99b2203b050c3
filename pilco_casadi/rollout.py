"""Horizon propagation: p(x_t) -> p(x_{t+1}) by moment matching, T steps as one CasADi Function.

One PILCO step (DESIGN.md section 3), for a state x ~ N(m, s) of dimension ``Dx``:

1. augment x with (sin x_i, cos x_i) for the angle indices: the augmented state ``xa`` (``Dxa = Dx + 2k``);
2. the RBF policy on ``xa[policy_inputs]`` gives the unsquashed action v, squashed to
   u = u_max (9 sin v + sin 3v) / 8;
3. the GP input is ``g = [xa[gp_inputs]; u]``; the GP predicts the state difference Delta;
4. m' = m + E[Delta], s' = s + cov[Delta] + cov[x, Delta] + cov[x, Delta]^T.

Cross-covariances are chained through the blocks' ``V = s^{-1} cov[input, output]`` outputs, so no input
covariance is ever inverted. The cost is the saturating cost on the augmented state.

The horizon Function is built once per :class:`Structure` (n, shapes, T); GP data, hyperparameters and policy
parameters are its inputs, so new data of the same size do not trigger a rebuild.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from . import cost as _cost
from . import moments as _moments
from . import policy as _policy
from ._validation import as_covariance, as_index_list, as_matrix, as_vector

__all__ = [
    "Structure",
    "step_function",
    "horizon_function",
    "value_function",
    "predict_trajectory",
    "exploration_weight",
    "gp_input_index",
    "controller_function",
]


@dataclass(frozen=True)
class Structure:
    """The shapes that fix a horizon graph.

    Attributes
    ----------
    n : number of GP training points
    Dx : state dimension (the GP predicts all ``Dx`` state differences, so E = Dx)
    U : number of actions
    nc : number of RBF centres
    T : horizon length (steps)
    angles : state indices augmented with (sin, cos), pairs appended in this order after the state
    gp_inputs : indices into the augmented state that feed the GP (the action follows them)
    policy_inputs : indices into the augmented state that feed the policy
    """

    n: int
    Dx: int
    U: int
    nc: int
    T: int
    angles: tuple[int, ...]
    gp_inputs: tuple[int, ...]
    policy_inputs: tuple[int, ...]

    def __post_init__(self) -> None:
        for name in ("n", "Dx", "U", "nc", "T"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        as_index_list("angles", self.angles, self.Dx)
        as_index_list("gp_inputs", self.gp_inputs, self.Dxa)
        as_index_list("policy_inputs", self.policy_inputs, self.Dxa)

    @property
    def Dxa(self) -> int:
        """Dimension of the augmented state [x; sin x_i, cos x_i for i in angles]."""
        return self.Dx + 2 * len(self.angles)

    @property
    def Dgp(self) -> int:
        """GP input dimension: ``len(gp_inputs) + U``."""
        return len(self.gp_inputs) + self.U

    @property
    def Dpi(self) -> int:
        """Policy input dimension."""
        return len(self.policy_inputs)


def gp_input_index(structure: Structure) -> list[int]:
    """Indices of the GP input inside the joint vector [xa; u] (augmented state, then action)."""
    return list(structure.gp_inputs) + [structure.Dxa + j for j in range(structure.U)]


def _sym(name: str, rows: int, cols: int = 1) -> ca.MX:
    return ca.MX.sym(name, rows, cols)


@functools.lru_cache(maxsize=32)
def step_function(structure: Structure) -> ca.Function:
    """One PILCO step p(x_t) -> p(x_{t+1}) with the squashed RBF policy, as a casadi.Function.

    Inputs
    ------
    m (Dx, 1), s (Dx, Dx) : the state distribution at time t
    X (n, Dgp), beta (n, Dx), log_hyp (Dx, Dgp + 2), iK (n, n Dx) : GP data (see moments.gp_moments_function)
    centres (nc, Dpi), targets (nc, U), log_ell (U, Dpi), u_max (U, 1) : the policy

    Outputs
    -------
    m_next (Dx, 1), s_next (Dx, Dx) : the state distribution at time t + 1 (symmetric)
    u_mean (U, 1), u_cov (U, U) : the action distribution at time t
    """
    st = structure
    Dx, U, Dxa = st.Dx, st.U, st.Dxa
    m, s = _sym("m", Dx), _sym("s", Dx, Dx)
    X, beta = _sym("X", st.n, st.Dgp), _sym("beta", st.n, Dx)
    log_hyp, iK = _sym("log_hyp", Dx, st.Dgp + 2), _sym("iK", st.n, st.n * Dx)
    centres, targets = _sym("centres", st.nc, st.Dpi), _sym("targets", st.nc, U)
    log_ell, u_max = _sym("log_ell", U, st.Dpi), _sym("u_max", U)

    if st.angles:
        aug = _moments.augment_function(Dx, list(st.angles))(m=m, s=s)
        ma, sa = aug["M"], aug["S"]
    else:
        ma, sa = m, s
    sa = 0.5 * (sa + sa.T)

    pi = list(st.policy_inputs)
    pol = _policy.squashed_rbf_policy_function(st.Dpi, U, st.nc)(
        m=ma[pi], s=sa[pi, pi], centres=centres, targets=targets, log_ell=log_ell, u_max=u_max
    )
    sq = {"M": pol["M"], "S": pol["S"]}
    c_xa_u = ca.mtimes(sa[:, pi], pol["V"])  # cov[xa, u] = cov[xa, x_pi] s_pi^{-1} cov[x_pi, u]

    mz = ca.vertcat(ma, sq["M"])
    sz = ca.vertcat(ca.horzcat(sa, c_xa_u), ca.horzcat(c_xa_u.T, sq["S"]))
    sz = 0.5 * (sz + sz.T)

    gi = gp_input_index(st)
    gp = _moments.gp_moments_function(st.n, st.Dgp, Dx)(
        m=mz[gi], s=sz[gi, gi], X=X, beta=beta, log_hyp=log_hyp, iK=iK
    )
    c_x_d = ca.mtimes(sz[:Dx, gi], gp["V"])  # cov[x, Delta]; x is the head of xa
    m_next = m + gp["M"]
    s_next = s + gp["S"] + c_x_d + c_x_d.T
    s_next = 0.5 * (s_next + s_next.T)
    return ca.Function(
        "pilco_step",
        [m, s, X, beta, log_hyp, iK, centres, targets, log_ell, u_max],
        [m_next, s_next, sq["M"], sq["S"]],
        ["m", "s", "X", "beta", "log_hyp", "iK", "centres", "targets", "log_ell", "u_max"],
        ["m_next", "s_next", "u_mean", "u_cov"],
    )


@functools.lru_cache(maxsize=32)
def _state_cost_function(Dx: int, angles: tuple[int, ...]) -> ca.Function:
    """Saturating cost of the augmented state for x ~ N(m, s): (m, s, target, W) -> (mean, var)."""
    m, s = _sym("m", Dx), _sym("s", Dx, Dx)
    Dxa = Dx + 2 * len(angles)
    target, W = _sym("target", Dxa), _sym("W", Dxa, Dxa)
    if angles:
        aug = _moments.augment_function(Dx, list(angles))(m=m, s=s)
        ma, sa = aug["M"], aug["S"]
    else:
        ma, sa = m, s
    c = _cost.saturating_cost_function(Dxa)(m=ma, s=0.5 * (sa + sa.T), target=target, W=W)
    return ca.Function(
        "state_cost", [m, s, target, W], [c["mean"], c["var"]], ["m", "s", "target", "W"], ["mean", "var"]
    )


_DATA_INPUTS = ("X", "beta", "log_hyp", "iK")
_POLICY_INPUTS = ("centres", "targets", "log_ell", "u_max")


@functools.lru_cache(maxsize=16)
def horizon_function(structure: Structure) -> ca.Function:
    """The T-step prediction from p(x_0) = N(mu0, S0) as one casadi.Function.

    Inputs
    ------
    mu0 (Dx, 1), S0 (Dx, Dx), the GP data and policy inputs of :func:`step_function`,
    target (Dxa, 1), W (Dxa, Dxa) : saturating cost on the augmented state,
    b (1, 1) : exploration weight of eq. 5

    Outputs
    -------
    M (Dx, T+1), S (Dx, Dx (T+1)) : means and covariances of x_0 .. x_T (S horizontally stacked)
    cost_mean (1, T+1), cost_var (1, T+1) : E[c(x_t)] and var[c(x_t)] for t = 0 .. T
    J (1, 1) : sum_{t=1}^{T} E[c_t] + b sqrt(var[c_t])   (eq. 2 when b = 0, eq. 5 otherwise)
    """
    st = structure
    step = step_function(st)
    cost = _state_cost_function(st.Dx, st.angles)
    mu0, S0 = _sym("mu0", st.Dx), _sym("S0", st.Dx, st.Dx)
    data = {k: _sym(k, *step.size_in(k)) for k in _DATA_INPUTS + _POLICY_INPUTS}
    target, W, b = _sym("target", st.Dxa), _sym("W", st.Dxa, st.Dxa), _sym("b", 1)
    m, s = mu0, 0.5 * (S0 + S0.T)
    Ms, Ss, cm, cv = [m], [s], [], []
    c0 = cost(m, s, target, W)
    cm.append(c0[0])
    cv.append(c0[1])
    J = 0
    for _ in range(st.T):
        out = step(m=m, s=s, **data)
        m, s = out["m_next"], out["s_next"]
        c_mean, c_var = cost(m, s, target, W)
        Ms.append(m)
        Ss.append(s)
        cm.append(c_mean)
        cv.append(c_var)
        # sqrt of var + 1e-12: var[c] can reach 0 where the gradient of sqrt is unbounded; 1e-12 shifts
        # sigma by at most 1e-6, far below the cost's own resolution.
        J = J + c_mean + b * ca.sqrt(ca.fmax(c_var, 0) + 1e-12)
    names = ["mu0", "S0", *_DATA_INPUTS, *_POLICY_INPUTS, "target", "W", "b"]
    inputs = [mu0, S0, *(data[k] for k in _DATA_INPUTS + _POLICY_INPUTS), target, W, b]
    return ca.Function(
        "pilco_horizon",
        inputs,
        [ca.horzcat(*Ms), ca.horzcat(*Ss), ca.horzcat(*cm), ca.horzcat(*cv), J],
        names,
        ["M", "S", "cost_mean", "cost_var", "J"],
    )


@functools.lru_cache(maxsize=16)
def value_function(structure: Structure) -> ca.Function:
    """Value J and its exact gradient with respect to the policy parameters.

    Inputs are those of :func:`horizon_function`, with the policy parameters replaced by ``theta``
    ((nc Dpi + nc U + U Dpi, 1), layout of :func:`pilco_casadi.policy.pack_rbf`). Outputs: ``J`` (1, 1),
    ``dJ`` (n_theta, 1).
    """
    st = structure
    hor = horizon_function(st)
    shape = _policy.RBFPolicyShape(st.Dpi, st.U, st.nc)
    theta = _sym("theta", shape.size)
    centres, targets, log_ell = _policy.unpack_rbf(theta, shape)
    sym = {k: _sym(k, *hor.size_in(k)) for k in ("mu0", "S0", *_DATA_INPUTS, "u_max", "target", "W", "b")}
    J = hor(centres=centres, targets=targets, log_ell=log_ell, **sym)["J"]
    dJ = ca.gradient(J, theta)
    names = ["theta", *sym]
    return ca.Function("pilco_value", [theta, *sym.values()], [J, dJ], names, ["J", "dJ"])


def exploration_weight(trial: int, n_trials: int, b0: float) -> float:
    """Exploration weight b of eq. 5 for a policy search before trial ``trial`` (0-based) of ``n_trials``.

    b goes linearly from ``b0`` (first learned trial) to 0 (last learned trial); with one trial it is 0.
    """
    if n_trials < 1 or not 0 <= trial < n_trials:
        raise ValueError(f"trial: expected 0 <= trial < n_trials = {n_trials}, got {trial}")
    if n_trials == 1:
        return 0.0
    return float(b0) * (1.0 - trial / (n_trials - 1))


def _structure_from_arrays(X, Y, log_hyp, policy, mu0, T, angles, gp_inputs, policy_inputs) -> Structure:
    mu0 = as_vector("mu0", mu0)
    Dx = mu0.shape[0]
    angles = tuple(as_index_list("angles", angles, Dx))
    Dxa = Dx + 2 * len(angles)
    gp_inputs = tuple(as_index_list("gp_inputs", gp_inputs, Dxa))
    policy_inputs = tuple(as_index_list("policy_inputs", policy_inputs, Dxa))
    centres = as_matrix("policy['centres']", policy["centres"], None, len(policy_inputs))
    targets = as_matrix("policy['targets']", policy["targets"], centres.shape[0])
    U = targets.shape[1]
    X = as_matrix("X", X, None, len(gp_inputs) + U)
    as_matrix("Y", Y, X.shape[0], Dx)
    as_matrix("log_hyp", log_hyp, Dx, X.shape[1] + 2)
    if int(T) != T or T < 1:
        raise ValueError(f"T: expected a positive integer, got {T!r}")
    return Structure(X.shape[0], Dx, U, centres.shape[0], int(T), angles, gp_inputs, policy_inputs)


def predict_trajectory(
    X, Y, log_hyp, policy: dict[str, Any], mu0, S0, T: int, angles, gp_inputs, policy_inputs, cost: dict[str, Any]
) -> dict[str, Any]:
    """Predict p(x_1) ... p(x_T) under a squashed RBF policy, with the expected cost and its gradient.

    Parameters
    ----------
    X : (n, len(gp_inputs) + U) array, GP training inputs (indexed augmented state, then action)
    Y : (n, Dx) array, GP training targets (state differences)
    log_hyp : (Dx, len(gp_inputs) + U + 2) array, GP hyperparameters (layout of :mod:`pilco_casadi.gp`)
    policy : dict with ``centres`` (nc, len(policy_inputs)), ``targets`` (nc, U), ``log_ell``
        (U, len(policy_inputs)) and ``u_max`` (U,)
    mu0 : (Dx,) array, S0 : (Dx, Dx) array, the start distribution
    T : int, horizon length
    angles : state indices augmented with (sin, cos), appended in this order after the state
    gp_inputs, policy_inputs : indices into the augmented state
    cost : dict with ``target`` (Dxa,) and ``W`` (Dxa, Dxa) of the saturating cost on the augmented state

    Returns
    -------
    dict with ``M`` (T+1, Dx), ``S`` (T+1, Dx, Dx), ``cost_mean`` (T+1,), ``cost_var`` (T+1,), ``J`` (float,
    sum of E[c_t] for t = 1..T) and ``dJ``, a dict of gradients of J with keys ``centres``, ``targets``,
    ``log_ell`` shaped like ``policy``.
    """
    for key in ("centres", "targets", "log_ell", "u_max"):
        if key not in policy:
            raise ValueError(f"policy: expected a dict with key {key!r}, got keys {sorted(policy)}")
    for key in ("target", "W"):
        if key not in cost:
            raise ValueError(f"cost: expected a dict with key {key!r}, got keys {sorted(cost)}")
    st = _structure_from_arrays(X, Y, log_hyp, policy, mu0, T, angles, gp_inputs, policy_inputs)
    mu0 = as_vector("mu0", mu0, st.Dx)
    S0 = as_covariance("S0", S0, st.Dx)
    log_ell = as_matrix("policy['log_ell']", policy["log_ell"], st.U, st.Dpi)
    u_max = as_vector("policy['u_max']", policy["u_max"], st.U)
    if np.any(u_max <= 0):
        raise ValueError(f"policy['u_max']: expected positive bounds, got {u_max}")
    target = as_vector("cost['target']", cost["target"], st.Dxa)
    W = as_matrix("cost['W']", cost["W"], st.Dxa, st.Dxa)
    from .gp import kernel_factors

    beta, iK = kernel_factors(X, Y, log_hyp)
    data = dict(X=np.asarray(X, float), beta=beta, log_hyp=np.asarray(log_hyp, float), iK=np.hstack(list(iK)))
    pol = dict(centres=np.asarray(policy["centres"], float), targets=np.asarray(policy["targets"], float))
    out = horizon_function(st)(mu0=mu0, S0=S0, log_ell=log_ell, u_max=u_max, target=target, W=W, b=0, **data, **pol)
    shape = _policy.RBFPolicyShape(st.Dpi, st.U, st.nc)
    theta = _policy.pack_rbf(pol["centres"], pol["targets"], log_ell, shape)
    grad = value_function(st)(
        theta=theta, mu0=mu0, S0=S0, u_max=u_max, target=target, W=W, b=0, **data
    )
    dc, dt, dl = (np.asarray(ca.DM(v)) for v in _policy.unpack_rbf(ca.DM(grad["dJ"]), shape))
    Mt = np.asarray(out["M"]).T
    St = np.asarray(out["S"]).reshape(st.Dx, st.T + 1, st.Dx).transpose(1, 0, 2)
    return {
        "M": Mt,
        "S": St,
        "cost_mean": np.asarray(out["cost_mean"]).ravel(),
        "cost_var": np.asarray(out["cost_var"]).ravel(),
        "J": float(out["J"]),
        "dJ": {"centres": dc, "targets": dt, "log_ell": dl},
    }


def controller_function(structure: Structure, theta, u_max, name: str = "policy") -> ca.Function:
    """The deterministic bounded policy on the plant state, with its parameters embedded.

    Parameters
    ----------
    structure : Structure (only Dx, U, nc, angles and policy_inputs are used)
    theta : (n_theta,) policy parameters (layout of :func:`pilco_casadi.policy.pack_rbf`)
    u_max : (U,) action bounds
    name : name of the Function

    Returns
    -------
    casadi.Function ``x`` (Dx, 1) -> ``u`` (U, 1): augment x with (sin, cos) of the angles, take the policy
    inputs, evaluate the RBF network and squash to [-u_max, u_max]. It can be saved (``.save``), loaded with
    ``casadi.Function.load`` and turned into C code.
    """
    st = structure
    shape = _policy.RBFPolicyShape(st.Dpi, st.U, st.nc)
    theta = as_vector("theta", theta, shape.size)
    u_max = as_vector("u_max", u_max, st.U)
    centres, targets, log_ell = _policy.unpack_rbf(theta, shape)
    beta = _policy.rbf_beta(centres, targets, log_ell)  # solved once here, not at every call
    x = ca.SX.sym("x", st.Dx)
    xa = ca.vertcat(x, *[f(x[i]) for i in st.angles for f in (ca.sin, ca.cos)])
    v = _policy._rbf_network_cached(st.Dpi, st.U, st.nc)(xa[list(st.policy_inputs)], centres, beta, log_ell)
    u = _policy.squash(v, ca.DM(u_max))
    return ca.Function(name, [x], [u], ["x"], ["u"])
