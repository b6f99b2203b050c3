"""Algorithm 1 end to end: the pendulum swing-up is learned on its FMU; the pieces behave as specified."""

import dataclasses
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings, StallSettings, is_solved, learn, training_data
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from pilco_casadi.plants.trajectory import Trajectory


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
    from pilco_casadi.plotting import plot_run

    assert plot_run(tmp_path) == [tmp_path / "learning_curve.png", tmp_path / "final_trial.png"]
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
    from pilco_casadi.moments.horizon import lost_track_step

    for rec in result.trials[1:]:
        S = np.load(tmp_path / f"prediction_{rec.index:02d}.npz")["S"].reshape(2, sc.steps + 1, 2).transpose(1, 0, 2)
        step = lost_track_step(S, sc.angles)
        assert rec.predicted_lost_s == (None if step is None else pytest.approx(step * sc.dt, abs=1e-9))
    assert result.trials[0].predicted_lost_s is None  # nothing is predicted for the random trial
    # the last trial's immediate cost in its last second is what `solved` says
    last = Trajectory.load(tmp_path / f"trial_{len(result.trials) - 1:02d}.npz")
    assert is_solved(sc, last.times, last.costs)
    # the pictures are drawn from files checked against the run's manifest: an edited summary is refused
    from pilco_casadi.errors import IntegrityError

    text = (tmp_path / "summary.json").read_text()
    (tmp_path / "summary.json").write_text(text.replace('"solved": true', '"solved": false', 1))
    with pytest.raises(IntegrityError, match="summary.json"):
        plot_run(tmp_path)


@pytest.mark.parametrize("preset, expected", [(None, 1), ("2", 2)])
def test_the_command_runs_openblas_single_threaded_unless_told_otherwise(preset, expected):
    # a fresh interpreter: the variable only takes effect if set before NumPy loads OpenBLAS
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = ("import pilco_casadi.cli, numpy, threadpoolctl; "
            "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['internal_api'] == 'openblas'))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert int(out.stdout.strip()) == min(expected, os.cpu_count())


def _record(index, predicted, solved=False, start="previous"):
    from pilco_casadi.learning.learner import TrialRecord

    return TrialRecord(index=index, kind="learned", steps=40, experience_s=4.0 * (index + 1), actual_cost=30.0,
                       predicted_cost=predicted, solved=solved, search_message="STOP: TOTAL NO. OF ITERATIONS",
                       search_start=start)


def test_a_stall_is_a_run_of_learned_trials_whose_predicted_costs_stay_within_the_tolerance():
    from pilco_casadi.learning.learner import _stall

    random = _record(0, None, start=None)
    random.kind = "random"
    st = LearnSettings(stall=StallSettings(trials=3, tolerance=0.5))
    flat = [random, _record(1, 36.0), _record(2, 36.4), _record(3, 36.2), _record(4, 36.3)]
    assert "trials 2-4 span 0.200 <= 0.5" in _stall(flat, st)
    assert _stall(flat[:3], st) is None  # fewer than 3 learned trials
    assert _stall(flat, LearnSettings(stall=StallSettings(trials=3, tolerance=0.1))) is None
    assert _stall(flat, LearnSettings()) is None  # off by default, as in the paper
    flat[3].solved = True
    assert _stall(flat, st) is None  # a solved trial is no stall
    # when the run judges its policies, a solved trial whose policy is not robust is no way out of the stall
    flat[3].success_rate = 0.75
    assert "trials 2-4" in _stall(flat, st)
    flat[3].success_rate = 0.9
    assert _stall(flat, st) is None
    flat[3].solved = False  # a robust policy ends the stall even when its own trial failed
    assert _stall(flat, st) is None
    # after a restart, the trials before it no longer count
    after = [random, _record(1, 36.0), _record(2, 36.4), _record(3, 36.2, start="stall"),
             _record(4, 36.3), _record(5, 36.3)]
    assert _stall(after, st) is None
    assert "trials 4-6" in _stall([*after, _record(6, 36.1)], st)


def test_a_stalled_run_restarts_its_policy_search_from_a_fresh_initial_policy(tmp_path):
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1)
    search = PolicySearchSettings(max_iter=20, max_time_s=1e4)
    # any two learned trials count as a stall: the third learned trial (index 3) restarts
    st = LearnSettings(seed=7, trials=3, search=search, stall=StallSettings(trials=2, tolerance=1e9))
    result = learn(sc, st, tmp_path / "stall", log=None)
    assert [t.search_start for t in result.trials] == [None, "previous", "previous", "stall"]
    plain = learn(sc, LearnSettings(seed=7, trials=3, search=search), tmp_path / "plain", log=None)
    # the same run up to the restart, another policy after it
    np.testing.assert_array_equal(result.trajectories[2].states, plain.trajectories[2].states)
    assert not np.array_equal(result.theta, plain.theta)
    for bad in (dict(trials=1), dict(trials=-2), dict(tolerance=-1.0), dict(tolerance=np.nan), dict(mode="fresh")):
        with pytest.raises(ValueError, match=f"stall.{next(iter(bad))}"):
            StallSettings(**bad)


def test_a_competing_stall_restart_executes_the_better_of_the_fresh_and_the_current_policy(tmp_path, monkeypatch):
    import pilco_casadi.learning.multistart as ms

    gaps = []  # the gap of each competing search, as the learner computes it, is what its record stores
    real_gap = ms.compete_gap
    monkeypatch.setattr(ms, "compete_gap", lambda starts, result: gaps.append(real_gap(starts, result)) or 0.042)
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1)
    search = PolicySearchSettings(max_iter=20, max_time_s=1e4)
    restart = learn(sc, LearnSettings(seed=7, trials=3, search=search, stall=StallSettings(trials=2, tolerance=1e9)),
                    tmp_path / "restart", log=None)
    compete = learn(sc, LearnSettings(seed=7, trials=3, search=search,
                                      stall=StallSettings(trials=2, tolerance=1e9, mode="compete")),
                    tmp_path / "compete", log=None)
    # the same run up to the stall (nothing more is drawn for the competing start)
    for a, b in zip(restart.trajectories[:3], compete.trajectories[:3]):
        np.testing.assert_array_equal(a.states, b.states)
    last = compete.trials[3]
    message = last.search_message
    assert "0 stall" in message and "1 previous" in message  # both searches ran, and the record names them
    won = "previous" if "(previous) won" in message else "stall"
    assert last.search_start == won
    assert gaps == [None] and last.compete_gap == 0.042  # the fresh start won: no gap (0.042 from the stand-in)
    assert all(t.compete_gap is None for t in [*restart.trials, *compete.trials[:3]])  # no competing search
    # the fresh start is the restart's own start, so the executed policy is predicted at most as costly as the
    # restart's (b = 0 here, so the objective is the predicted cost); the two searches of the fresh start run
    # the same optimiser on the same numbers, in another process, which may round differently: 1e-9 relative
    assert sc.b0 == 0.0
    fresh = restart.trials[3].predicted_cost
    assert last.predicted_cost <= fresh * (1 + 1e-9)
    # the current policy's search is the one trial 3 makes without a stall rule; it is executed only when it
    # ends more than the tolerance (1e9 here, so never) below the fresh one
    plain = learn(sc, LearnSettings(seed=7, trials=3, search=search), tmp_path / "plain", log=None)
    assert won == "stall" and abs(last.predicted_cost - fresh) <= 1e-9 * fresh
    assert f"1 previous {plain.trials[3].predicted_cost:.4f}" in message


def test_the_competing_searches_a_stuck_policy_won_in_a_row_are_counted_from_the_records():
    from pilco_casadi.learning.learner import TrialRecord, _competes_lost, compete_limit_trial

    def won(index, cost, gap=0.05, start="previous"):  # the current policy won by 5 % of the fresh objective
        rec = _record(index, cost, start=start)
        rec.compete_gap = gap
        return rec

    random = _record(0, None, start=None)
    random.kind = "random"
    st = LearnSettings(stall=StallSettings(trials=2, tolerance=0.5, mode="compete", compete_limit=2))
    assert st.stall.compete_close == 0.15
    # trials 1-2 flat: trial 3 searches on a stall, and the current policy wins; so does it at 4 and 5
    row = [random, _record(1, 20.0), _record(2, 20.1), won(3, 20.0), won(4, 20.05, start="perturbed"), won(5, 20.0)]
    assert [_competes_lost(row[:k], st) for k in range(2, 7)] == [0, 0, 1, 2, 3]
    # a stall search that restarted (the fresh policy won, or the limit made it restart) ends the row
    assert _competes_lost([*row, _record(6, 20.0, start="stall")], st) == 0
    # and so does a learned trial that was not searched on a stall (trial 5: the costs of trials 3-4 moved apart)
    assert _competes_lost([*row[:4], won(4, 12.0)], st) == 2
    assert _competes_lost([*row[:4], won(4, 12.0), won(5, 11.0)], st) == 0
    # and a win by more than compete_close: a policy predicted far better than any fresh one is no stuck one
    assert _competes_lost([*row, won(6, 20.0, gap=0.2)], st) == 0
    assert _competes_lost([*row[:5], won(5, 20.0, gap=0.2)], LearnSettings(stall=StallSettings(
        trials=2, mode="compete", compete_limit=2, compete_close=0.25))) == 3
    assert _competes_lost([*row[:5], won(5, 20.0, gap=None)], st) == 0  # a record from before the gap existed
    # replayed on a run's records: trial 5 is the first whose stall search the limit of 2 turns into a restart
    assert compete_limit_trial(row, st) == 5
    assert compete_limit_trial(row, LearnSettings(stall=StallSettings(trials=2, mode="compete", compete_limit=3))) \
        is None  # 3 wins in a row only before a trial 6 that these records do not have
    assert compete_limit_trial(row, LearnSettings(stall=StallSettings(trials=2, mode="compete"))) is None  # no limit
    # the gap is part of the record a checkpoint stores, so a resumed run counts the same row
    stored = [TrialRecord.from_dict(json.loads(json.dumps(dataclasses.asdict(r)))) for r in row]
    assert [r.compete_gap for r in stored] == [None, None, None, 0.05, 0.05, 0.05]
    assert _competes_lost(stored, st) == 3
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="stall.compete_limit"):
            StallSettings(compete_limit=bad)
    for bad in (0.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="stall.compete_close"):
            StallSettings(compete_close=bad)


def test_at_the_compete_limit_the_stall_search_restarts_from_fresh_policies_alone(tmp_path, monkeypatch):
    import pilco_casadi.learning.learner as learner_module

    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1)
    search = PolicySearchSettings(max_iter=20, max_time_s=1e4)
    restart = learn(sc, LearnSettings(seed=7, trials=3, search=search, stall=StallSettings(trials=2, tolerance=1e9)),
                    tmp_path / "restart", log=None)
    # as if the current policy had won the competing searches before: the stall of trial 3 restarts instead
    monkeypatch.setattr(learner_module, "_competes_lost", lambda records, settings, full=None: 1)
    log = io.StringIO()
    limited = learn(sc, LearnSettings(seed=7, trials=3, search=search, stall=StallSettings(
        trials=2, tolerance=1e9, mode="compete", compete_limit=1)), tmp_path / "limited", log=log)
    assert limited.trials[3].search_start == "stall" and "previous" not in limited.trials[3].search_message
    for a, b in zip(restart.trajectories, limited.trajectories):  # the run that mode = "restart" makes
        np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(restart.theta, limited.theta)
    assert "and the current policy won the last 1 competing search by less than 15% of the fresh objective; the " \
           "policy search starts from a fresh initial policy\n" in log.getvalue()


LINEAR_QUADRATIC_PENDULUM = """
name = "pendulum-linear-quadratic"
fmu = "pendulum"
state = ["theta", "dtheta"]
action = ["u"]
angles = [0]
dt = 0.1
duration_s = 2.0
mu0 = [0.0, 0.0]
S0 = [0.01, 0.01]
u_max = [2.5]
gp_inputs = [1, 2, 3]
policy_inputs = [1, 2, 3]
policy = "linear"
trials = 2
[cost]
kind = "quadratic"
target = [3.141592653589793, 0.0, 0.0, -1.0]
W = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.01, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
"""


@pytest.mark.slow
def test_a_linear_policy_with_a_quadratic_cost_is_learned_end_to_end_on_the_pendulum(tmp_path):
    import casadi as ca

    from pilco_casadi.learning.learner import _initial_policy
    from pilco_casadi.learning.runs import trial_model
    from pilco_casadi.learning.scenarios import immediate_cost, load_scenario

    path = tmp_path / "linear.toml"
    path.write_text(LINEAR_QUADRATIC_PENDULUM)
    sc = load_scenario(path)
    assert (sc.policy, sc.cost_kind) == ("linear", "quadratic")
    settings = LearnSettings(seed=2, search=PolicySearchSettings(max_iter=30))
    result = learn(sc, settings, tmp_path / "run", log=None)
    assert [t.kind for t in result.trials] == ["random", "learned", "learned"] and result.theta.shape == (4,)
    # the trials record the quadratic cost of the true states
    tr = result.trajectories[-1]
    th = tr.states[:, 0]
    d = np.column_stack([th - np.pi, tr.states[:, 1], np.sin(th), np.cos(th) + 1])
    np.testing.assert_allclose(tr.costs, 0.01 * d[:, 1] ** 2 + d[:, 2] ** 2 + d[:, 3] ** 2, rtol=1e-12)
    np.testing.assert_array_equal(tr.costs, immediate_cost(sc, tr.states))
    # the saved policy is the squashed linear policy u = 2.5 sat(W [dtheta, sin, cos] + b) of the final theta
    policy = ca.Function.load(str(tmp_path / "run" / "policy.casadi"))
    W, b = result.theta[:3], result.theta[3]
    for x in ([0.3, -1.0], [2.0, 0.5]):
        v = W @ np.array([x[1], np.sin(x[0]), np.cos(x[0])]) + b
        assert float(policy(np.array(x))) == pytest.approx(2.5 * (9 * np.sin(v) + np.sin(3 * v)) / 8, rel=1e-12)
    # each search lowered the model's predicted cost below that of the policy it started from
    start = _initial_policy(sc, np.random.default_rng(2))
    for K, before in ((1, start), (2, None)):
        model = trial_model(tmp_path / "run", K)
        before = model.theta_before if before is None else before
        assert model.predict(model.theta)["J"] < model.predict(before)["J"]
