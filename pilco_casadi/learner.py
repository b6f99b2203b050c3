"""Algorithm 1 of the paper: random trials, then GP learning, policy search and a trial on the plant, repeated.

:func:`learn` runs a :class:`~pilco_casadi.scenarios.Scenario` end to end on its FMU plant and writes, after
every trial, the trajectory (``trial_XX.npz``), the summary (``summary.json``) and the current policy
(``policy.casadi``) into the output folder, so nothing is lost when a run stops early.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from . import moments as _moments
from . import policy as _policy
from . import rollout as _rollout
from .gp import GPModel, GPSettings
from .optimize import PolicySearchSettings, minimise
from .scenarios import Scenario, immediate_cost

__all__ = ["LearnSettings", "TrialRecord", "LearningResult", "learn", "training_data", "is_solved", "open_plant"]


@dataclass
class LearnSettings:
    """Settings of a learning run beyond the scenario's own.

    Attributes
    ----------
    seed : seed of the run's numpy Generator (start states, random actions, measurement noise, policy init)
    trials : number of learned trials; None takes the scenario's
    search : policy-search settings
    gp : GP training settings
    stop_when_solved : stop after the first solved trial
    """

    seed: int = 0
    trials: int | None = None
    search: PolicySearchSettings = field(default_factory=lambda: PolicySearchSettings(max_iter=150))
    gp: GPSettings = field(default_factory=GPSettings)
    stop_when_solved: bool = False


@dataclass
class TrialRecord:
    """One trial of a learning run (JSON-serialisable).

    ``predicted_cost`` and ``actual_cost`` are sums over t = 1..T of the expected (moment matching) and the
    immediate (true state) saturating costs; they are None for random trials where nothing was predicted.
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


@dataclass
class LearningResult:
    """Outcome of :func:`learn`.

    Attributes
    ----------
    scenario : the scenario
    trials : one record per trial, random trials first
    trajectories : the plant trajectories, in trial order
    theta : (n_theta,) final policy parameters (layout of :func:`pilco_casadi.policy.pack_rbf`)
    structure : the policy/GP structure of the final policy
    policy : casadi.Function ``x`` (Dx,) -> ``u`` (U,), the bounded (squashed) final policy
    out_dir : where the files were written (None if nowhere)
    wall_s : wall time of the run
    """

    scenario: Scenario
    trials: list[TrialRecord]
    trajectories: list[Any]
    theta: np.ndarray
    policy: ca.Function
    out_dir: Path | None
    wall_s: float

    @property
    def solved(self) -> bool:
        return any(t.solved for t in self.trials)

    @property
    def experience_to_solve_s(self) -> float | None:
        for t in self.trials:
            if t.solved:
                return t.experience_s
        return None


def open_plant(scenario: Scenario):
    """The scenario's plant as an :class:`~pilco_casadi.plant.FMUPlant` (built-in FMUs built on demand)."""
    from .plant import FMUPlant

    path = Path(scenario.fmu)
    if not scenario.fmu.endswith(".fmu"):
        from .fmu_build import fmu_path

        path = fmu_path(scenario.fmu)
    return FMUPlant(path, scenario.state, scenario.action, scenario.dt, scenario.parameters or None,
                    action_bounds=(-scenario.u_max, scenario.u_max),
                    cost=lambda x: float(immediate_cost(scenario, np.asarray(x)[None])[0]))


def augment_states(states: np.ndarray, angles: list[int]) -> np.ndarray:
    """(N, Dx) states -> (N, Dx + 2k) [x, sin x_i, cos x_i for i in angles]."""
    if not angles:
        return states
    return np.hstack([states, np.stack([f(states[:, i]) for i in angles for f in (np.sin, np.cos)], axis=1)])


def training_data(scenario: Scenario, trajectories) -> tuple[np.ndarray, np.ndarray]:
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


def is_solved(scenario: Scenario, times: np.ndarray, costs: np.ndarray) -> bool:
    """True when the immediate cost stays below ``scenario.solved_cost`` at every step of the last
    ``solved_window_s`` seconds of a complete trial (DESIGN.md section 4)."""
    times = np.asarray(times, dtype=float)
    costs = np.asarray(costs, dtype=float)
    if len(times) < scenario.steps + 1:
        return False
    last = times >= times[-1] - scenario.solved_window_s - 1e-9
    return bool(np.all(costs[last] < scenario.solved_cost))


def _structure(scenario: Scenario, n: int) -> _rollout.Structure:
    return _rollout.Structure(
        n=n, Dx=scenario.Dx, U=scenario.U, nc=scenario.centres, T=scenario.steps,
        angles=tuple(scenario.angles), gp_inputs=tuple(scenario.gp_inputs),
        policy_inputs=tuple(scenario.policy_inputs),
    )


def _initial_policy(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    m, s, _ = _moments.augment_moments(scenario.mu0, scenario.S0, scenario.angles) if scenario.angles else (
        scenario.mu0, scenario.S0, None)
    pi = scenario.policy_inputs
    trig = [k for k, i in enumerate(pi) if i >= scenario.Dx]  # sin/cos inputs
    centres, targets, log_ell = _policy.init_rbf_policy(
        m[pi], s[np.ix_(pi, pi)], scenario.U, scenario.centres, scenario.u_max, rng, trig_inputs=trig
    )
    shape = _policy.RBFPolicyShape(len(pi), scenario.U, scenario.centres)
    return np.asarray(_policy.pack_rbf(centres, targets, log_ell, shape), dtype=float).ravel()


class _Log:
    def __init__(self, stream):
        self.stream = stream

    def __call__(self, text: str) -> None:
        if self.stream is not None:
            print(text, file=self.stream, flush=True)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def learn(
    scenario: Scenario,
    settings: LearnSettings | None = None,
    out_dir: str | Path | None = None,
    *,
    log=sys.stdout,
    plots: bool = True,
) -> LearningResult:
    """Run Algorithm 1 on the scenario's plant.

    Parameters
    ----------
    scenario : the learning problem
    settings : run settings (seed, number of trials, optimiser, GP training)
    out_dir : folder for trajectories, summary, policy and plots (created; None writes nothing)
    log : text stream for progress lines (None for silence)
    plots : write the learning-curve and final-trial plots into ``out_dir``

    Returns
    -------
    LearningResult
    """
    settings = settings or LearnSettings()
    say = _Log(log)
    rng = np.random.default_rng(settings.seed)
    n_learned = scenario.trials if settings.trials is None else int(settings.trials)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    t_run = time.perf_counter()
    T = scenario.steps
    records: list[TrialRecord] = []
    trajectories: list[Any] = []
    experience = 0.0
    theta = _initial_policy(scenario, rng)
    log_hyp = None
    say(f"[{scenario.name}] {scenario.random_trials} random trial(s), then {n_learned} learned; "
        f"dt = {scenario.dt} s, T = {T} steps, {scenario.centres} RBF centres, seed {settings.seed}")

    with open_plant(scenario) as plant:

        def run_trial(policy, kind: str) -> tuple[Any, float]:
            t0 = time.perf_counter()
            x0 = rng.multivariate_normal(scenario.mu0, scenario.S0)
            tr = plant.rollout(policy, x0, T, noise_std=scenario.noise_std, rng=rng)
            return tr, time.perf_counter() - t0

        def record(tr, kind, wall, **extra) -> TrialRecord:
            nonlocal experience
            experience += tr.duration
            costs = tr.costs
            rec = TrialRecord(
                index=len(records), kind=kind, steps=tr.n_steps, experience_s=round(experience, 10),
                actual_cost=float(np.sum(costs[1:])), solved=is_solved(scenario, tr.times, costs),
                trial_wall_s=wall, failed=tr.failed, **extra,
            )
            records.append(rec)
            trajectories.append(tr)
            if out is not None:
                tr.save(out / f"trial_{rec.index:02d}.npz")
            status = "SOLVED" if rec.solved else "not solved"
            pred = "" if rec.predicted_cost is None else f"predicted {rec.predicted_cost:7.3f}, "
            say(f"  trial {rec.index:2d} ({kind}): {pred}actual cost {rec.actual_cost:7.3f}, "
                f"experience {rec.experience_s:6.1f} s, {status}" + (f", FAILED: {rec.failed}" if rec.failed else ""))
            return rec

        for _ in range(scenario.random_trials):
            policy = _random_policy(scenario, rng)
            tr, wall = run_trial(policy, "random")
            record(tr, "random", wall, predicted_cost=None)
        policy_fn = None
        structure = None
        for i in range(n_learned):
            b = _rollout.exploration_weight(i, n_learned, scenario.b0) if scenario.b0 else 0.0
            X, Y = training_data(scenario, trajectories)
            t0 = time.perf_counter()
            gp = GPModel(settings.gp).fit(X, Y, log_hyp0=log_hyp)
            log_hyp = gp.log_hyp_
            gp_wall = time.perf_counter() - t0
            say(f"  GP: n = {X.shape[0]}, trained in {gp_wall:.1f} s")
            structure = _structure(scenario, X.shape[0])
            data = gp.moment_inputs()
            # converted to DM once: NumPy -> DM conversion of iK (n x nE) costs more than an evaluation at large n
            fixed = {k: ca.DM(v) for k, v in dict(mu0=scenario.mu0, S0=scenario.S0, u_max=scenario.u_max,
                                                  target=scenario.cost_target, W=scenario.cost_W, **data).items()}
            value = _rollout.value_function(structure)

            def fun(th: np.ndarray, b=b) -> tuple[float, np.ndarray]:
                r = value(theta=th, b=b, **fixed)
                return float(r["J"]), np.asarray(r["dJ"]).ravel()

            def progress(k: int, v: float, best: float) -> None:
                if k % 10 == 0:
                    say(f"    policy search: {k:4d} evaluations, J = {v:9.4f}, best {best:9.4f}")

            res = minimise(fun, theta, settings.search, callback=progress)
            theta = res.theta
            say(f"  policy search: J {res.initial_value:.3f} -> {res.value:.3f} in {res.n_iter} iterations "
                f"({res.n_eval} evaluations, {res.wall_s:.1f} s): {res.message}")
            pred = _rollout.horizon_function(structure)(
                **{k: v for k, v in fixed.items()}, b=0, **dict(zip(
                    ("centres", "targets", "log_ell"), _policy.unpack_rbf(ca.DM(theta), _policy_shape(structure)))))
            policy_fn = _rollout.controller_function(structure, theta, scenario.u_max)
            tr, wall = run_trial(_as_callable(policy_fn), "learned")
            rec = record(
                tr, "learned", wall, predicted_cost=float(np.sum(np.asarray(pred["cost_mean"]).ravel()[1:])),
                exploration_b=b, gp_wall_s=gp_wall, search_wall_s=res.wall_s, search_iterations=res.n_iter,
                search_message=res.message,
            )
            if out is not None:
                policy_fn.save(str(out / "policy.casadi"))
                np.savez(out / f"prediction_{rec.index:02d}.npz", M=np.asarray(pred["M"]).T,
                         S=np.asarray(pred["S"]), cost_mean=np.asarray(pred["cost_mean"]).ravel(),
                         cost_var=np.asarray(pred["cost_var"]).ravel(), theta=theta, log_hyp=log_hyp)
                _write_json(out / "summary.json", _summary(scenario, settings, records, time.perf_counter() - t_run))
            if settings.stop_when_solved and rec.solved:
                break
    if policy_fn is None:
        structure = _structure(scenario, 1)
        policy_fn = _rollout.controller_function(structure, theta, scenario.u_max)
    result = LearningResult(scenario, records, trajectories, theta, policy_fn, out, time.perf_counter() - t_run)
    if out is not None:
        policy_fn.save(str(out / "policy.casadi"))
        _write_json(out / "summary.json", _summary(scenario, settings, records, result.wall_s))
        if plots:
            _plots(result)
    say(f"[{scenario.name}] {'solved after ' + format(result.experience_to_solve_s, '.1f') + ' s of experience' if result.solved else 'not solved'}"
        f"; wall time {result.wall_s:.0f} s")
    return result


def _policy_shape(structure: _rollout.Structure):
    return _policy.RBFPolicyShape(structure.Dpi, structure.U, structure.nc)


def _as_callable(fn: ca.Function) -> Callable[[np.ndarray], np.ndarray]:
    def policy(x: np.ndarray) -> np.ndarray:
        return np.asarray(fn(x)).ravel()

    return policy


def _random_policy(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random actions within the bounds, one row per step."""
    return rng.uniform(-scenario.u_max, scenario.u_max, size=(scenario.steps, scenario.U))


def _summary(scenario: Scenario, settings: LearnSettings, records: list[TrialRecord], wall: float) -> dict[str, Any]:
    solved = [r for r in records if r.solved]
    return {
        "format": "pilco-casadi.summary/1",
        "scenario": scenario.name,
        "state_names": list(scenario.state),
        "action_names": list(scenario.action),
        "seed": settings.seed,
        "solved": bool(solved),
        "experience_to_solve_s": solved[0].experience_s if solved else None,
        "wall_s": wall,
        "trials": [asdict(r) for r in records],
    }


def _plots(result: LearningResult) -> None:
    from . import plotting

    out = result.out_dir
    assert out is not None
    sc = result.scenario
    try:
        plotting.plot_learning_curve([asdict(r) for r in result.trials], path=out / "learning_curve.png")
        tr = result.trajectories[-1]
        plotting.plot_trajectory(tr.times, tr.states, tr.actions, tr.costs,
                                 state_names=sc.state, action_names=sc.action, path=out / "final_trial.png",
                                 action_bounds=sc.u_max)
    except Exception as exc:  # a plot must never cost the run its results
        print(f"warning: plots not written: {exc}", file=sys.stderr)
