"""Algorithm 1 end to end: the pendulum swing-up is learned on its FMU; the pieces behave as specified."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pilco_casadi.learner import LearnSettings, is_solved, learn, training_data
from pilco_casadi.optimize import PolicySearchSettings
from pilco_casadi.scenarios import get_scenario
from pilco_casadi.trajectory import Trajectory


def test_solved_means_cost_below_threshold_over_the_whole_last_second():
    sc = get_scenario("pendulum")  # 4 s at 10 Hz: 41 samples, the last second is samples 30..40
    times = np.arange(41) * 0.1
    costs = np.full(41, 0.05)
    assert is_solved(sc, times, costs)
    costs[30] = 0.1  # the first sample of the window counts too
    assert not is_solved(sc, times, costs)
    costs[30], costs[29] = 0.05, 0.9  # before the window it does not
    assert is_solved(sc, times, costs)
    assert not is_solved(sc, times[:35], costs[:35])  # an incomplete trial is never solved


def test_training_data_are_augmented_inputs_and_observed_differences():
    sc = get_scenario("cartpole")
    rng = np.random.default_rng(0)
    states = rng.normal(size=(4, 4))
    observed = states + 0.01 * rng.normal(size=states.shape)
    actions = rng.normal(size=(3, 1))
    tr = Trajectory(np.arange(4) * 0.1, states, observed, actions, actions, np.zeros((3, 1), bool), None, 0.1,
                    tuple(sc.state), tuple(sc.action), 0.01)
    X, Y = training_data(sc, [tr, tr])
    assert X.shape == (6, 6) and Y.shape == (6, 4)
    o = observed[1]
    np.testing.assert_allclose(X[1], [o[0], o[1], o[3], np.sin(o[2]), np.cos(o[2]), actions[1, 0]])
    np.testing.assert_allclose(Y[:3], observed[1:] - observed[:-1])


@pytest.mark.slow
def test_pendulum_swing_up_is_learned_on_its_fmu(tmp_path):
    sc = get_scenario("pendulum").replace(centres=20)
    settings = LearnSettings(seed=3, trials=5, search=PolicySearchSettings(max_iter=40), stop_when_solved=True)
    result = learn(sc, settings, tmp_path, log=None)
    assert result.solved, [(t.kind, round(t.actual_cost, 2)) for t in result.trials]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"] == "pendulum" and summary["state_names"] == ["theta", "dtheta"]
    assert summary["solved"] and summary["experience_to_solve_s"] == result.experience_to_solve_s
    assert all({"experience_s", "predicted_cost", "actual_cost", "solved"} <= set(t) for t in summary["trials"])
    for name in ("policy.casadi", "learning_curve.png", "final_trial.png", "trial_00.npz"):
        assert (tmp_path / name).stat().st_size > 0
    # the saved policy is the bounded controller on the plant state
    import casadi as ca

    policy = ca.Function.load(str(tmp_path / "policy.casadi"))
    u = np.asarray(policy(np.array([0.3, -1.0]))).ravel()
    assert u.shape == (1,) and abs(u[0]) <= sc.u_max[0]
    # each learned trial records when its prediction loses track of the angle, from its saved prediction
    from pilco_casadi.rollout import lost_track_step

    for rec in result.trials[1:]:
        S = np.load(tmp_path / f"prediction_{rec.index:02d}.npz")["S"].reshape(2, sc.steps + 1, 2).transpose(1, 0, 2)
        step = lost_track_step(S, sc.angles)
        assert rec.predicted_lost_s == (None if step is None else pytest.approx(step * sc.dt, abs=1e-9))
    assert result.trials[0].predicted_lost_s is None  # nothing is predicted for the random trial
    # the last trial's immediate cost in its last second is what `solved` says
    last = Trajectory.load(tmp_path / f"trial_{len(result.trials) - 1:02d}.npz")
    assert is_solved(sc, last.times, last.costs)


@pytest.mark.parametrize("preset, expected", [(None, "1"), ("2", "2")])
def test_the_command_runs_openblas_single_threaded_unless_told_otherwise(preset, expected):
    # a fresh interpreter: the variable only takes effect if set before NumPy loads OpenBLAS
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = ("import os, sys; import pilco_casadi.cli; "
            "assert 'numpy' not in sys.modules, 'cli imported NumPy at import time'; "
            "print(os.environ['OPENBLAS_NUM_THREADS'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
