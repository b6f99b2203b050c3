"""The horizon curriculum of a scenario: the first learned trials predict and run a shorter horizon, which grows
by its rule to the scenario's; off unless the scenario has one."""

import math

import numpy as np
import pytest

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning import Learner, LearnSettings, Scenario, StallSettings, learn
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings


def _two_link(**changes):
    return get_scenario("double-pendulum").replace(**changes)  # dt 0.1 s, 30 steps


def test_without_a_curriculum_every_trial_has_the_scenario_horizon():
    sc = _two_link()
    assert sc.horizon_start_s is None and sc.horizon_steps([0.0, 1.0, 0.0]) == sc.steps == 30


def test_the_horizon_grows_when_its_end_is_predicted_cheap_or_after_patience_trials():
    sc = _two_link(horizon_start_s=1.5, horizon_step_s=0.5, horizon_end_cost=0.3, horizon_patience=3)
    assert sc.horizon_steps([]) == 15  # ceil(1.5 / 0.1), not 16 from a rounding error of 1.5 / 0.1
    assert sc.horizon_steps([0.9]) == 15
    assert sc.horizon_steps([0.3]) == 20  # at or below horizon_end_cost: one growth of ceil(0.5 / 0.1) steps
    assert sc.horizon_steps([0.9, 0.9]) == 15
    assert sc.horizon_steps([0.9, 0.9, 0.9]) == 20  # patience: three trials with one horizon
    assert sc.horizon_steps([0.9, 0.9, 0.9, 0.1]) == 25  # the count starts again at each growth
    assert sc.horizon_steps([None, None, None]) == 20  # a non-finite end cost never grows it; patience does
    assert sc.horizon_steps([0.0] * 10) == 30  # never beyond the scenario's horizon
    assert _two_link(horizon_start_s=9.0).horizon_steps([]) == 30
    tiny = _two_link(horizon_start_s=0.01, horizon_step_s=0.01, horizon_patience=1)
    assert tiny.horizon_steps([1.0]) == 2  # at least one step, and one step more at each growth


@pytest.mark.parametrize("bad, key", [
    (dict(horizon_start_s=0.0), "horizon_start_s"), (dict(horizon_start_s=-1.0), "horizon_start_s"),
    (dict(horizon_start_s=math.inf), "horizon_start_s"), (dict(horizon_start_s=True), "horizon_start_s"),
    (dict(horizon_step_s=0.0), "horizon_step_s"), (dict(horizon_step_s=None), "horizon_step_s"),
    (dict(horizon_end_cost=math.nan), "horizon_end_cost"), (dict(horizon_patience=0), "horizon_patience"),
    (dict(horizon_patience=1.5), "horizon_patience"),
])
def test_bad_values_are_refused_naming_the_key(bad, key):
    with pytest.raises(InvalidArgumentError, match=key):
        _two_link(**bad)


def test_a_scenario_stored_before_the_curriculum_has_none_and_the_curriculum_is_stored():
    sc = _two_link(horizon_start_s=1.5, horizon_patience=3)
    assert Scenario.from_dict(sc.to_dict()).to_dict() == sc.to_dict()
    old = _two_link().to_dict()
    for key in ("horizon_start_s", "horizon_step_s", "horizon_end_cost", "horizon_patience"):
        del old[key]  # a checkpoint written before the curriculum existed
    assert Scenario.from_dict(old).to_dict() == _two_link().to_dict()


def test_a_stall_counts_only_the_trials_of_the_next_horizon():
    from pilco_casadi.learning.learner import TrialRecord, _stall

    def rec(index, steps, cost):
        return TrialRecord(index=index, kind="learned", steps=steps, experience_s=float(index), actual_cost=cost,
                           predicted_cost=cost, solved=False, search_start="previous", horizon_steps=steps)

    st = LearnSettings(stall=StallSettings(trials=3, tolerance=0.5))
    records = [rec(1, 20, 10.0), rec(2, 20, 10.1), rec(3, 30, 10.2), rec(4, 30, 10.3)]
    assert _stall(records, st, 30, 30) is None  # two trials of 30 steps: the ones of 20 do not count
    assert "trials 3-5" in _stall([*records, rec(5, 30, 10.2)], st, 30, 30)
    assert _stall([*records, rec(5, 30, 10.2)], st, 40, 40) is None  # the next search has another horizon
    old = [rec(i, 30, 10.0) for i in (1, 2, 3)]
    for r in old:
        r.horizon_steps = None  # records written before the field: the scenario's horizon
    assert "trials 1-3" in _stall(old, st, 30, 30)


def _short_run(seed=5):
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1,  # dt 0.1 s: 20 steps
                                          horizon_start_s=1.0, horizon_step_s=0.5, horizon_end_cost=-1.0,
                                          horizon_patience=1)
    st = LearnSettings(seed=seed, trials=4, search=PolicySearchSettings(max_iter=15, max_time_s=1e4))
    st.evaluation.rollouts = 2
    return sc, st


@pytest.fixture(scope="module")
def curriculum_run(tmp_path_factory):
    sc, st = _short_run()
    out = tmp_path_factory.mktemp("curriculum")
    return learn(sc, st, out, log=None), out


def test_each_learned_trial_predicts_and_runs_its_horizon_and_only_whole_trials_are_judged(curriculum_run):
    result, out = curriculum_run
    # patience 1: the horizon grows by 5 steps after every learned trial, from 10 to the scenario's 20
    assert [t.horizon_steps for t in result.trials] == [None, 10, 15, 20, 20]
    assert [tr.n_steps for tr in result.trajectories] == [20, 10, 15, 20, 20]  # random trials keep their length
    np.testing.assert_allclose([t.experience_s for t in result.trials], np.cumsum([2.0, 1.0, 1.5, 2.0, 2.0]))
    for t in result.trials[1:]:
        pred = np.load(out / f"prediction_{t.index:02d}.npz")
        assert pred["cost_mean"].shape == (t.horizon_steps + 1,)
        assert t.predicted_cost == pytest.approx(float(np.sum(pred["cost_mean"][1:])), rel=1e-12)
        assert t.predicted_end_cost == pytest.approx(float(pred["cost_mean"][-1]), rel=1e-12)
    # a shorter trial is never solved, and its policy (searched for the start of a trial) is not evaluated
    assert [t.solved for t in result.trials[1:3]] == [False, False]
    assert [t.success_rate is None for t in result.trials] == [True, True, True, False, False]


def test_the_model_of_a_shorter_trial_rebuilt_from_its_run_predicts_that_trial_horizon(curriculum_run):
    from pilco_casadi.learning.runs import trial_model

    result, out = curriculum_run
    rec = result.trials[1]
    tm = trial_model(out, 1)
    assert tm.problem.structure.T == rec.horizon_steps == 10
    assert tm.problem.predict(tm.theta)["J"] == pytest.approx(rec.predicted_cost, rel=1e-9)


def test_a_run_with_a_curriculum_resumed_after_a_kill_is_the_same_bit_for_bit(curriculum_run, tmp_path):
    result, _ = curriculum_run
    sc, st = _short_run()
    first = Learner(sc, st, tmp_path, log=None)
    first.random_trial()
    first.learned_trial()  # the horizons of the rest follow from the records the checkpoint holds
    first.close()
    again = learn(sc, st, tmp_path, log=None, resume=True)
    assert again.resumed_from == 2
    assert [t.horizon_steps for t in again.trials] == [t.horizon_steps for t in result.trials]
    for a, b in zip(again.trajectories, result.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(again.theta, result.theta)


def test_a_resume_refuses_records_whose_horizons_the_curriculum_rule_no_longer_gives(monkeypatch, tmp_path):
    sc, st = _short_run()
    first = Learner(sc, st, tmp_path, log=None)
    first.random_trial()
    first.learned_trial()
    first.learned_trial()
    first.close()
    monkeypatch.setattr(Scenario, "horizon_steps", lambda self, end_costs: 10)  # as if the rule had changed
    with pytest.raises(InvalidArgumentError, match="trial 2 predicted 15 steps, but the scenario's horizon "
                                                   "curriculum gives 10"):
        learn(sc, st, tmp_path, log=None, resume=True)


def test_without_a_curriculum_the_records_hold_the_scenario_horizon():
    sc, st = _short_run()
    st.trials = 1
    result = learn(sc.replace(horizon_start_s=None), st, None, log=None)
    assert [t.horizon_steps for t in result.trials] == [None, 20]
    assert result.trajectories[1].n_steps == 20


def test_gp_mpc_plans_over_its_own_horizon_and_runs_whole_trials():
    sc, st = _short_run()
    st.trials, st.controller, st.evaluation.rollouts = 1, "mpc", 0
    st.handover.mode = "off"
    st.mpc.horizon = 5
    result = learn(sc, st, None, log=None)
    assert [tr.n_steps for tr in result.trajectories] == [20, 20]
