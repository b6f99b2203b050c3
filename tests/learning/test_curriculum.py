"""The horizon curriculum: the first learned trials predict and run a shorter horizon, which grows by its rule to
the scenario's; off by default, as in the paper."""

import numpy as np
import pytest

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning import CurriculumSettings, Learner, LearnSettings, StallSettings, learn
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings


def test_off_by_default_every_trial_has_the_scenario_horizon():
    assert LearnSettings().curriculum == CurriculumSettings(start_s=None)
    assert CurriculumSettings().steps(0.1, 40, [0.0, 1.0, 0.0]) == 40


def test_the_horizon_grows_when_its_end_is_predicted_cheap_or_after_patience_trials():
    c = CurriculumSettings(start_s=1.5, step_s=0.5, end_cost=0.3, patience=3)
    assert c.steps(0.1, 30, []) == 15  # ceil(1.5 / 0.1), not 16 from a rounding error of 1.5 / 0.1
    assert c.steps(0.1, 30, [0.9]) == 15
    assert c.steps(0.1, 30, [0.3]) == 20  # at or below end_cost: one growth of ceil(0.5 / 0.1) steps
    assert c.steps(0.1, 30, [0.9, 0.9]) == 15
    assert c.steps(0.1, 30, [0.9, 0.9, 0.9]) == 20  # patience: three trials with one horizon
    assert c.steps(0.1, 30, [0.9, 0.9, 0.9, 0.1]) == 25  # the count starts again at each growth
    assert c.steps(0.1, 30, [None, None, None]) == 20  # a non-finite end cost never grows it; patience does
    assert c.steps(0.1, 30, [0.0] * 10) == 30  # never beyond the scenario's horizon
    assert CurriculumSettings(start_s=9.0).steps(0.1, 30, []) == 30
    assert CurriculumSettings(start_s=0.01, step_s=0.01, patience=1).steps(0.1, 30, [1.0]) == 2  # at least 1 step


@pytest.mark.parametrize("bad, key", [
    (dict(start_s=0.0), "start_s"), (dict(start_s=-1.0), "start_s"), (dict(start_s=np.inf), "start_s"),
    (dict(start_s=True), "start_s"), (dict(step_s=0.0), "step_s"), (dict(step_s=None), "step_s"),
    (dict(end_cost=np.nan), "end_cost"), (dict(patience=0), "patience"), (dict(patience=1.5), "patience"),
])
def test_bad_values_are_refused_naming_the_key(bad, key):
    with pytest.raises(InvalidArgumentError, match=f"curriculum.{key}"):
        CurriculumSettings(**bad)


def test_gp_mpc_plans_over_its_own_horizon_and_refuses_a_curriculum():
    with pytest.raises(InvalidArgumentError, match="curriculum.start_s"):
        LearnSettings(controller="mpc", curriculum=CurriculumSettings(start_s=1.0))


def test_settings_without_a_curriculum_read_as_off_and_the_curriculum_is_stored():
    st = LearnSettings(curriculum=CurriculumSettings(start_s=1.5))
    assert LearnSettings.from_dict(st.to_dict()) == st
    old = LearnSettings().to_dict()
    del old["curriculum"]  # a checkpoint written before the curriculum existed
    assert LearnSettings.from_dict(old).curriculum.start_s is None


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
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0, random_trials=1)  # dt 0.1 s: 20 steps
    st = LearnSettings(seed=seed, trials=4, search=PolicySearchSettings(max_iter=15, max_time_s=1e4),
                       curriculum=CurriculumSettings(start_s=1.0, step_s=0.5, end_cost=-1.0, patience=1))
    return sc, st


@pytest.fixture(scope="module")
def curriculum_run(tmp_path_factory):
    sc, st = _short_run()
    out = tmp_path_factory.mktemp("curriculum")
    st.evaluation.rollouts = 2
    return learn(sc, st, out, log=None), out


def test_each_learned_trial_predicts_and_runs_its_horizon_and_only_whole_trials_are_judged(curriculum_run):
    result, out = curriculum_run
    sc = result.scenario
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
    assert sc.steps == 20


def test_a_run_with_a_curriculum_resumed_after_a_kill_is_the_same_bit_for_bit(curriculum_run, tmp_path):
    result, _ = curriculum_run
    sc, st = _short_run()
    st.evaluation.rollouts = 2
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


def test_without_a_curriculum_the_records_hold_the_scenario_horizon(tmp_path):
    sc, st = _short_run()
    st.curriculum = CurriculumSettings()
    st.trials = 1
    result = learn(sc, st, None, log=None)
    assert [t.horizon_steps for t in result.trials] == [None, 20]
    assert result.trajectories[1].n_steps == 20
