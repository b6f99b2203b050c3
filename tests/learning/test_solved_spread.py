"""A wider start of the policy search once a learned trial is solved (``Scenario.solved_start_spread``)."""

import sys

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings, learn, trial_model
from pilco_casadi.learning.scenarios import Scenario, get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from pilco_casadi.learning.settings import EvaluationSettings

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
    del old["solved_start_spread"], old["solved_spread_rate"]
    assert (Scenario.from_dict(old).solved_start_spread, Scenario.from_dict(old).solved_spread_rate) == (None, None)


def test_with_a_spread_rate_the_evaluated_success_decides_and_a_trial_not_evaluated_falls_back_to_solved():
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_rate=0.75)
    assert not sc.widens_search(True, 0.05)  # a lucky solved trial of a policy that solves 1 of 20
    assert sc.widens_search(False, 0.8)  # a policy that swings up from most starts, unlucky in its own trial
    assert sc.widens_search(True, 0.75) and not sc.widens_search(True, 0.7)
    assert sc.widens_search(True, None) and not sc.widens_search(False, None)  # not evaluated
    assert SCENARIO.widens_search(True, 0.0) and not SCENARIO.widens_search(False, 1.0)  # None: solved decides


@pytest.mark.parametrize("bad", [0, -0.5, 1.01, float("nan"), "0.75", True])
def test_a_spread_rate_is_a_success_rate_in_zero_to_one_or_none(bad):
    with pytest.raises(ValueError, match="solved_spread_rate"):
        SCENARIO.replace(solved_start_spread=2.0, solved_spread_rate=bad)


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


def test_with_a_spread_rate_the_search_widens_after_the_first_policy_that_reaches_it(tmp_path, capsys):
    # pendulum seed 2 judged over 8 rollouts (one BLAS thread): learned trial 2 is not solved, but its policy solves
    # 8 of 8 fresh rollouts; trial 3 is the first one solved
    settings = LearnSettings(seed=2, trials=5, evaluation=EvaluationSettings(rollouts=8), search=SETTINGS.search)
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_rate=0.5)
    run = learn(sc, settings, tmp_path / "rate", log=sys.stdout)
    learned = [r for r in run.trials if r.kind == "learned"]
    first_solved = next(i for i, r in enumerate(learned) if r.solved)
    first_rate = next(i for i, r in enumerate(learned) if r.success_rate >= 0.5)
    assert first_rate < first_solved < len(learned) - 1  # the premise: the policy swings up before a trial is solved
    assert [r.search_spread for r in learned] == [1.0] * (first_rate + 1) + [2.0] * (len(learned) - first_rate - 1)
    out = capsys.readouterr().out
    assert "from N(mu0, 2 S0) once a learned policy solves at least 0.5 of its 8 evaluation rollouts" in out
    widened = learned[first_rate]
    assert (f"search start: N(mu0, 2 S0), trial {widened.index}'s policy having solved {widened.success_rate:.2f} of "
            f"its evaluation rollouts (at least 0.5)") in out
