"""A wider start of the policy search once a learned trial is solved (``Scenario.solved_start_spread``)."""

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings, learn, trial_model
from pilco_casadi.learning.scenarios import Scenario, get_scenario
from pilco_casadi.learning.search import PolicySearchSettings

# pendulum seed 0, four learned trials: trial 3 is the first one solved (one BLAS thread), so trial 4 searches wider
SCENARIO = get_scenario("pendulum").replace(centres=10)
SETTINGS = LearnSettings(seed=0, trials=4, search=PolicySearchSettings(max_iter=30, max_time_s=1e4))


def test_the_search_spread_is_the_start_spread_until_a_learned_trial_was_solved():
    sc = SCENARIO.replace(start_spread=1.5, solved_start_spread=3.0)
    assert (sc.search_spread(False), sc.search_spread(True)) == (1.5, 3.0)
    assert SCENARIO.search_spread(True) == SCENARIO.start_spread  # None: one spread throughout, as before


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "2", True])
def test_a_solved_start_spread_is_a_positive_number_or_none(bad):
    with pytest.raises(ValueError, match="solved_start_spread"):
        SCENARIO.replace(solved_start_spread=bad)


def test_a_scenario_written_before_it_existed_reads_as_one_spread_throughout():
    old = SCENARIO.to_dict()
    del old["solved_start_spread"]
    assert Scenario.from_dict(old).solved_start_spread is None


def test_after_the_first_solved_trial_the_search_predicts_from_the_wider_start(tmp_path, capsys):
    plain = learn(SCENARIO, SETTINGS, tmp_path / "plain", log=None)
    wide = learn(SCENARIO.replace(solved_start_spread=2.0), SETTINGS, tmp_path / "wide", log=None)
    learned = [r for r in wide.trials if r.kind == "learned"]
    first = next(i for i, r in enumerate(learned) if r.solved)
    assert first < len(learned) - 1  # the premise: a trial after the first solved one
    assert [r.search_spread for r in learned] == [1.0] * (first + 1) + [2.0] * (len(learned) - first - 1)
    # the same run up to the first search after it, and another search from there
    k = learned[first + 1].index
    for a, b in zip(plain.trajectories[:k], wide.trajectories[:k], strict=True):
        np.testing.assert_array_equal(a.states, b.states)
    assert not np.array_equal(plain.trajectories[k].actions, wide.trajectories[k].actions)
    # the trial's objective, rebuilt from the run folder, is the one the search had: from N(mu0, 2 S0)
    model = trial_model(tmp_path / "wide", k)
    np.testing.assert_array_equal(np.array(model.problem.fixed["S0"]), 2.0 * SCENARIO.S0)
    assert np.array(trial_model(tmp_path / "wide", k - 1).problem.fixed["S0"]).tolist() == SCENARIO.S0.tolist()
    assert model.problem.predict(model.theta)["J"] == pytest.approx(learned[first + 1].predicted_cost, rel=1e-12)
