"""Several policy searches per learned trial: the starts drawn from the run's Generator as documented, the best
predicted J wins, the same run wherever the searches run and when resumed, and one start is the learner as it
was."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning import Learner, LearnSettings, StartSettings, learn, trial_model
from pilco_casadi.learning import checkpoint as ckpt
from pilco_casadi.learning import multistart as ms
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings, minimise


def short(starts: int = 1, seed: int = 4, trials: int = 2, client=None):
    """Pendulum, 2 s trials, 10 centres, 20 iterations per search, no time cap that could cut a search short."""
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1)
    st = LearnSettings(seed=seed, trials=trials, search=PolicySearchSettings(max_iter=20, max_time_s=1e4),
                       starts=StartSettings(n=starts), client=client)
    return sc, st


def assert_same_runs(a, b) -> None:
    for x, y in zip(a.trajectories, b.trajectories, strict=True):
        for name in ("states", "observed", "actions", "costs"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert [(r.predicted_cost, r.search_start, r.search_message) for r in a.trials] == [
        (r.predicted_cost, r.search_start, r.search_message) for r in b.trials]


def test_the_starts_are_drawn_from_one_number_of_the_run_generator():
    theta = np.array([0.5, -3.0, 0.0, 2.0])
    fresh_calls = []

    def fresh(rng):
        fresh_calls.append(rng)
        return rng.normal(size=4)

    rng, twin = np.random.default_rng(11), np.random.default_rng(11)
    first = ms.Start("previous", theta)
    assert ms.draw_starts(theta, first, StartSettings(n=1), rng, fresh) == [first]  # one start: nothing drawn
    assert rng.bit_generator.state == twin.bit_generator.state and not fresh_calls
    starts = ms.draw_starts(theta, first, StartSettings(n=5, perturbation=0.2), rng, fresh)
    assert [s.kind for s in starts] == ["previous", "fresh", "perturbed", "fresh", "perturbed"]
    seed = int(twin.integers(2**63))  # exactly one draw from the run's Generator
    assert rng.bit_generator.state == twin.bit_generator.state
    np.testing.assert_array_equal(starts[1].theta, np.random.default_rng([seed, 1]).normal(size=4))
    e = np.random.default_rng([seed, 2]).standard_normal(4)
    np.testing.assert_array_equal(starts[2].theta, theta + 0.2 * np.array([1.0, 3.0, 1.0, 2.0]) * e)
    again = ms.draw_starts(theta, first, StartSettings(n=5, perturbation=0.2), np.random.default_rng(11), fresh)
    for a, b in zip(starts, again):
        np.testing.assert_array_equal(a.theta, b.theta)


def test_the_lowest_value_wins_and_ties_go_to_the_lowest_start():
    def outcome(index, value):
        return ms.StartOutcome(index, None if value is None else np.zeros(2), value, 1.0, 3, 4, 0.1, "ok")

    assert ms.best_start([outcome(0, 3.0), outcome(1, 2.0), outcome(2, 2.5)]) == 1
    assert ms.best_start([outcome(0, 2.0), outcome(1, None), outcome(2, 2.0)]) == 0
    assert ms.best_start([outcome(0, None), outcome(1, None)]) is None
    # a handicapped start wins only when it ends more than its handicap below the others
    assert ms.best_start([outcome(0, 3.0), outcome(1, 2.6)], [0.0, 0.5]) == 0
    assert ms.best_start([outcome(0, 3.0), outcome(1, 2.4)], [0.0, 0.5]) == 1


def test_after_a_stall_the_trial_is_a_restart_unless_a_competing_current_policy_wins():
    def outcome(index, value):
        return ms.StartOutcome(index, np.zeros(2), value, 1.0, 3, 4, 0.1, "ok")

    th = np.zeros(2)
    stall = [ms.Start("stall", th), ms.Start("fresh", th), ms.Start("perturbed", th)]
    ends = [outcome(0, 3.0), outcome(1, 2.9), outcome(2, 2.6)]
    # the plain rule (restart, or several starts without a stall): the lowest wins; after a stall the trial is one
    assert ms._winner(stall, ends) == (2, "stall")
    assert ms._winner([ms.Start("previous", th), *stall[1:]], ends) == (2, "perturbed")
    # competing: the current policy and its perturbed copies must end more than the margin below every fresh start
    competing = [*stall, ms.Start("previous", th)]
    assert ms._winner(competing, [*ends, outcome(3, 2.5)], 0.5) == (1, "stall")  # 2.5 and 2.6 are not < 2.9 - 0.5
    assert ms._winner(competing, [*ends, outcome(3, 2.3)], 0.5) == (3, "previous")  # the stall is not left
    assert ms._winner(competing[:2] + competing[3:], [ends[0], ends[1], outcome(2, 2.3)], 0.0) == (2, "previous")
    assert ms._winner(competing, [outcome(k, None) for k in range(4)], 0.5) == (None, "kept")


def test_a_competing_win_of_the_current_policy_is_measured_against_the_best_fresh_start():
    def result(values, winner):
        outcomes = [ms.StartOutcome(k, np.zeros(2), v, 1.0, 3, 4, 0.1, "ok") for k, v in enumerate(values)]
        return ms.MultiStartResult(np.zeros(2), "previous", winner, 0.1, 3, "", outcomes)

    th = np.zeros(2)
    starts = [ms.Start("stall", th), ms.Start("fresh", th), ms.Start("previous", th)]
    assert ms.compete_gap(starts, result([20.0, 19.8, 19.2], 2)) == pytest.approx((19.8 - 19.2) / 19.8, rel=1e-15)
    assert ms.compete_gap(starts, result([20.0, 19.8, 4.95], 2)) == pytest.approx(0.75, rel=1e-15)
    perturbed = [*starts[:2], ms.Start("perturbed", th), starts[2]]
    assert ms.compete_gap(perturbed, result([20.0, 19.8, 18.0, 19.0], 2)) == pytest.approx(1.8 / 19.8, rel=1e-15)
    assert ms.compete_gap(starts, result([20.0, 19.8, 19.6], 1)) is None  # a fresh start won
    assert ms.compete_gap(starts, result([None, None, 19.6], 2)) is None  # no fresh value to compare with
    assert ms.compete_gap(starts, result([None, None, None], None)) is None


@pytest.mark.parametrize("changes, match", [(dict(n=0), "starts.n"), (dict(n=2.0), "starts.n"),
                                            (dict(perturbation=0.0), "starts.perturbation"),
                                            (dict(perturbation=float("nan")), "starts.perturbation")])
def test_start_settings_refuse_bad_values(changes, match):
    with pytest.raises(InvalidArgumentError, match=rf"^{match}: expected"):
        StartSettings(**changes)


def test_the_client_is_no_part_of_a_run_and_old_settings_have_one_start():
    st = LearnSettings(starts=StartSettings(n=3), client="tcp://127.0.0.1:8786")
    d = st.to_dict()
    assert "client" not in d and d["starts"] == {"n": 3, "perturbation": 0.1}
    assert LearnSettings.from_dict(json.loads(json.dumps(d))).client is None
    old = {k: v for k, v in LearnSettings().to_dict().items() if k != "starts"}  # a checkpoint from before
    assert LearnSettings.from_dict(old).starts == StartSettings(n=1)
    with pytest.raises(InvalidArgumentError, match="^client: expected None, a scheduler address"):
        LearnSettings(client=3)


def test_a_start_solved_as_a_job_is_the_same_search_as_in_this_process_bit_for_bit(tmp_path):
    sc, st = short(trials=1)
    learn(sc, st, tmp_path, log=None)
    model = trial_model(tmp_path, 1)
    theta0 = model.theta_before if model.theta_before is not None else model.theta
    here = minimise(lambda th: model.objective(th), theta0, st.search)
    job = ms.StartJob(0, theta0, model.structure, {k: np.asarray(v) for k, v in model.fixed.items()}, model.b,
                      st.search, st.compile)
    out = ms.solve_start(job)
    np.testing.assert_array_equal(out.theta, here.theta)
    assert (out.value, out.initial_value, out.n_iter, out.n_eval) == (here.value, here.initial_value, here.n_iter,
                                                                      here.n_eval)


def test_one_start_never_takes_the_multi_start_path(monkeypatch, tmp_path):
    def refuse(*args, **kw):
        raise AssertionError("the multi-start path ran with one start")

    monkeypatch.setattr(ms, "draw_starts", refuse)
    monkeypatch.setattr(ms, "search_from_starts", refuse)
    sc, st = short(starts=1)
    result = learn(sc, st, tmp_path, log=None)
    assert [r.search_start for r in result.trials[1:]] == ["previous", "previous"]
    assert not any("starts ended at" in r.search_message for r in result.trials)


@pytest.mark.slow
def test_several_starts_give_one_run_in_local_processes_on_dask_and_when_resumed(tmp_path):
    from distributed import Client, LocalCluster

    sc, st = short(starts=3, trials=3)
    local = learn(sc, st, tmp_path / "local", log=None)
    assert all("starts ended at 0 previous" in r.search_message for r in local.trials[1:])
    assert {r.search_start for r in local.trials[1:]} <= {"previous", "fresh", "perturbed"}
    # the same searches on a Dask cluster give the same run
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster, set_as_default=False) as client:
        on_dask = learn(sc, short(starts=3, trials=3, client=client)[1], tmp_path / "dask", log=None)
    assert_same_runs(local, on_dask)
    # stopped after its second trial and resumed, the run goes on with the same starts
    with Learner(sc, st, tmp_path / "resumed", log=None) as first:
        first.random_trial()
        first.learned_trial()
    resumed = learn(sc, st, tmp_path / "resumed", log=None, resume=True)
    assert resumed.resumed_from == 2
    assert_same_runs(local, resumed)
    assert ckpt.read_checkpoint(tmp_path / "resumed").rng_state == ckpt.read_checkpoint(tmp_path / "local").rng_state
    # and it is another run than the one of a single start: the starts changed the searches
    single = learn(sc, short(starts=1, trials=3)[1], None, log=None)
    assert not np.array_equal(single.theta, local.theta)
