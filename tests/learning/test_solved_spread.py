"""A wider start of the policy search once a learned trial is solved (``Scenario.solved_start_spread``)."""

import sys

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings, learn, trial_model, widening_costs
from pilco_casadi.learning.objective import value_problem
from pilco_casadi.learning.scenarios import Scenario, get_scenario
from pilco_casadi.learning.search import PolicySearchSettings, minimise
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
    for key in ("solved_start_spread", "solved_spread_rate", "solved_spread_cost", "solved_spread_keep",
                "widen_swing_up"):
        del old[key]
    read = Scenario.from_dict(old)
    assert (read.solved_start_spread, read.solved_spread_rate, read.solved_spread_cost,
            read.solved_spread_keep, read.widen_swing_up) == (None, None, None, None, False)


def test_with_a_spread_rate_the_evaluated_success_decides_and_a_trial_not_evaluated_falls_back_to_solved():
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_rate=0.75)
    assert not sc.widens_search(True, 0.05, 5.0, 40)  # a lucky solved trial of a policy that solves 1 of 20
    assert sc.widens_search(False, 0.8, 5.0, 40)  # a policy that swings up from most starts, unlucky in its own trial
    assert sc.widens_search(True, 0.75, 5.0, 40) and not sc.widens_search(True, 0.7, 5.0, 40)
    assert sc.widens_search(True, None, 5.0, 40) and not sc.widens_search(False, None, 5.0, 40)  # not evaluated
    # None: solved decides, whatever the prediction
    assert SCENARIO.widens_search(True, 0.0, 39.0, 40) and not SCENARIO.widens_search(False, 1.0, 1.0, 40)


def test_with_a_spread_cost_only_a_policy_predicted_to_swing_up_starts_the_wider_search():
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_cost=0.5)  # 0.5 x 25 steps = 12.5
    assert not sc.widens_search(True, 0.25, 19.5, 25)  # cartpole-hardware seed 134, trial 4: solved by luck
    assert sc.widens_search(True, 0.55, 5.2, 25)  # seed 82, trial 5: a swing-up, evaluated at 0.55
    assert sc.widens_search(True, None, 12.5, 25) and not sc.widens_search(True, None, 12.75, 25)  # exact in binary
    assert not sc.widens_search(False, None, 5.0, 25)  # and still only a solved trial
    assert not any(sc.widens_search(True, 1.0, bad, 25) for bad in (None, float("nan"), float("inf")))
    both = sc.replace(solved_spread_rate=0.75)  # both rules hold
    assert both.widens_search(False, 0.8, 5.0, 25)
    assert not both.widens_search(True, 0.7, 5.0, 25) and not both.widens_search(True, 0.8, 19.5, 25)


@pytest.mark.parametrize("bad", [0, -0.5, 1.01, float("nan"), "0.5", True])
def test_a_spread_cost_is_a_share_of_the_horizon_in_zero_to_one_or_none(bad):
    with pytest.raises(ValueError, match="solved_spread_cost"):
        SCENARIO.replace(solved_start_spread=2.0, solved_spread_cost=bad)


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


def test_a_wider_search_is_kept_unless_it_raises_the_cost_from_the_start_by_more_than_the_share():
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_keep=0.1)  # 0.1 x 25 steps = 2.5
    assert sc.keeps_swing_up(5.0, 7.5, 25) and not sc.keeps_swing_up(5.0, 7.5625, 25)  # exact in binary
    assert sc.keeps_swing_up(19.7, 19.4, 25)
    assert not sc.keeps_swing_up(4.92, 19.70, 25)  # cartpole-hardware seed 116, trial 13
    assert not sc.keeps_swing_up(4.92, float("nan"), 25) and sc.keeps_swing_up(float("inf"), 20.0, 25)
    assert SCENARIO.replace(solved_start_spread=2.0).keeps_swing_up(4.92, 25.0, 25)  # None: always kept


@pytest.mark.parametrize("bad", [0, -0.1, 1.5, float("nan"), "0.1", True])
def test_a_keep_share_is_in_zero_to_one_or_none(bad):
    with pytest.raises(ValueError, match="solved_spread_keep"):
        SCENARIO.replace(solved_start_spread=2.0, solved_spread_keep=bad)


def test_a_wider_search_that_drops_the_swing_up_is_made_again_from_the_start(tmp_path, capsys):
    # pendulum seed 0: trial 3 is the first one solved; from N(mu0, 10 S0) trial 4's search ends at a policy predicted
    # at 25.9 from S0 against 17.3 for trial 3's (a rise of 0.21 of the 40 steps). With one search per trial and no
    # stall, the search made again is the one of the run without the wider start, so the trial is that run's.
    wide = SCENARIO.replace(solved_start_spread=10.0)
    plain = learn(SCENARIO, SETTINGS, tmp_path / "plain", log=None)
    kept = learn(wide.replace(solved_spread_keep=1.0), SETTINGS, tmp_path / "kept", log=None)
    unkept = learn(wide, SETTINGS, tmp_path / "unkept", log=None)
    guarded = learn(wide.replace(solved_spread_keep=0.1), SETTINGS, tmp_path / "guarded", log=sys.stdout)
    k = next(r.index for r in plain.trials if r.kind == "learned" and r.solved) + 1
    assert k < len(plain.trials)  # the premise: a trial searched from the wider start
    # a share no rise exceeds changes nothing but the record
    for a, b in zip(unkept.trajectories, kept.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
    widening = kept.trials[k].widening
    assert widening["kept"] and widening["after"] - widening["before"] > 0.1 * SCENARIO.steps
    assert (kept.trials[k].search_spread, unkept.trials[k].widening) == (10.0, None)
    # a run made without the setting says where it would change the run: the same costs, from its folder
    assert widening_costs(tmp_path / "unkept", k) == (widening["before"], widening["after"], True)
    assert widening_costs(tmp_path / "kept", k) == (widening["before"], widening["after"], True)
    with pytest.raises(ValueError, match="after the first one"):
        widening_costs(tmp_path / "unkept", SCENARIO.random_trials)
    # under 0.1 the search is made again from S0, and the trial executes what the run without the wider start did
    assert guarded.trials[k].widening == {**widening, "kept": False}
    assert guarded.trials[k].search_spread == 1.0
    np.testing.assert_array_equal(guarded.trajectories[k].states, plain.trajectories[k].states)
    assert guarded.trials[k].predicted_cost == plain.trials[k].predicted_cost
    assert guarded.trials[k].search_iterations > plain.trials[k].search_iterations  # both searches are counted
    out = capsys.readouterr().out
    assert (f"the search from N(mu0, 10 S0) dropped the swing-up: from N(mu0, 1 S0) its policy is predicted at "
            f"{widening['after']:.2f} against {widening['before']:.2f} for the policy it started from (a rise above "
            f"0.1 x {SCENARIO.steps} steps); the search is made again from there") in out
    with pytest.raises(ValueError, match="searched again from the scenario's start"):  # the dropped policy is not saved
        widening_costs(tmp_path / "guarded", k)
    # its objective, rebuilt from the run folder, is the one from S0 that the executed search had
    model = trial_model(tmp_path / "guarded", k)
    assert np.array(model.problem.fixed["S0"]).tolist() == SCENARIO.S0.tolist()
    assert model.problem.predict(model.theta)["J"] == pytest.approx(guarded.trials[k].predicted_cost, rel=1e-12)


def test_the_hardware_cartpole_searches_again_from_s0_where_its_wider_search_drops_the_swing_up():
    hw = get_scenario("cartpole-hardware")
    assert (hw.solved_start_spread, hw.solved_spread_keep) == (2.0, 0.1)
    # the wider search waits for a swing-up, and the first one is searched again from 2 S0 within its trial
    assert (hw.solved_spread_cost, hw.widen_swing_up) == (0.5, True)
    assert not hw.widens_search(True, 0.25, 19.5, hw.steps) and hw.swings_up(6.7, hw.steps)  # seeds 134, 139
    assert not hw.keeps_swing_up(4.92, 19.70, hw.steps) and hw.keeps_swing_up(4.87, 5.50, hw.steps)  # seeds 116, 111


def test_with_a_spread_cost_a_solved_trial_predicted_above_it_does_not_widen_the_search(tmp_path, capsys):
    # pendulum seed 0: trial 3, the first one solved, is predicted at 0.433 of its 40 steps, trial 4 at 0.410
    plain = learn(SCENARIO, SETTINGS, tmp_path / "plain", log=None)
    learned = [r for r in plain.trials if r.kind == "learned"]
    first = next(r for r in learned if r.solved)
    share = first.predicted_cost / SCENARIO.steps
    low = min(r.predicted_cost for r in learned if r.index >= first.index) / SCENARIO.steps - 0.01
    assert first.index < learned[-1].index and low < share - 0.01  # the premise: trials after it
    wide = SCENARIO.replace(solved_start_spread=2.0)
    held = learn(wide.replace(solved_spread_cost=low), SETTINGS, tmp_path / "held", log=sys.stdout)
    # the wider search never starts: the run without the wider start
    assert [r.search_spread for r in held.trials if r.kind == "learned"] == [1.0] * len(learned)
    for a, b in zip(plain.trajectories, held.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
    assert f"and is predicted at most {low:g} x the horizon's steps from N(mu0, 1 S0)" in \
        capsys.readouterr().out
    # a share the solved trial's prediction is within: the run of the wider start alone
    unheld = learn(wide, SETTINGS, tmp_path / "unheld", log=None)
    let = learn(wide.replace(solved_spread_cost=share + 0.01), SETTINGS, tmp_path / "let", log=sys.stdout)
    assert [r.search_spread for r in let.trials] == [r.search_spread for r in unheld.trials]
    assert let.trials[first.index + 1].search_spread == 2.0
    for a, b in zip(unheld.trajectories, let.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
    assert (f"search start: N(mu0, 2 S0), trial {first.index} having been solved, predicted at "
            f"{first.predicted_cost:.2f} (at most {share + 0.01:g} x {SCENARIO.steps})") in capsys.readouterr().out


def test_widening_a_swing_up_needs_the_wider_start_and_the_cost_that_names_a_swing_up():
    with pytest.raises(ValueError, match="widen_swing_up: needs solved_start_spread"):
        SCENARIO.replace(solved_spread_cost=0.5, widen_swing_up=True)
    with pytest.raises(ValueError, match="widen_swing_up: needs"):
        SCENARIO.replace(solved_start_spread=2.0, widen_swing_up=True)
    with pytest.raises(ValueError, match="widen_swing_up: expected true or false"):
        SCENARIO.replace(solved_start_spread=2.0, solved_spread_cost=0.5, widen_swing_up=1)
    sc = SCENARIO.replace(solved_start_spread=2.0, solved_spread_cost=0.5, widen_swing_up=True)
    assert sc.swings_up(12.5, 25) and not sc.swings_up(12.75, 25) and not sc.swings_up(None, 25)
    assert SCENARIO.swings_up(39.0, 40)  # without a cost, any policy counts


# pendulum seed 0 with exploration (b from -0.2): trial 2's search from S0 is the first predicted at most 0.45 of
# the 40 steps (17.60, b = -0.133); widened in its trial, trial 2 is not solved; trial 3 widens its own and is solved
WIDEN = SCENARIO.replace(b0=-0.2, solved_start_spread=2.0, solved_spread_cost=0.45, solved_spread_keep=0.1)


def test_a_swing_up_found_from_the_start_is_searched_again_from_the_wider_start_in_its_trial(tmp_path, capsys):
    plain = learn(WIDEN, SETTINGS, tmp_path / "plain", log=None)  # the wider start only after a solved trial
    run = learn(WIDEN.replace(widen_swing_up=True), SETTINGS, tmp_path / "widen", log=sys.stdout)
    k = next(r.index for r in plain.trials if r.kind == "learned" and r.predicted_cost <= 0.45 * SCENARIO.steps)
    assert plain.trials[k].search_spread == 1.0 and run.trials[k].exploration_b != 0  # the premise
    for a, b in zip(plain.trajectories[:k], run.trajectories[:k], strict=True):  # the same run up to that trial
        np.testing.assert_array_equal(a.states, b.states)
    rec = run.trials[k]
    assert rec.widening["from_swing_up"] and rec.widening["kept"] and rec.search_spread == 2.0
    assert rec.widening["before"] == plain.trials[k].predicted_cost  # the search from S0 is the plain run's
    # the executed policy is the search from 2 S0 started at that swing-up, on the trial's model, with its b
    model = trial_model(tmp_path / "widen", k)
    np.testing.assert_array_equal(np.array(model.problem.fixed["S0"]), 2.0 * SCENARIO.S0)
    swing_up = trial_model(tmp_path / "plain", k).theta
    wide = value_problem(WIDEN, model.gp, SETTINGS.compile, SCENARIO.steps, 2.0)
    expected = minimise(lambda th: wide.objective(th, rec.exploration_b), swing_up, SETTINGS.search)
    np.testing.assert_array_equal(model.theta, expected.theta)
    assert rec.predicted_cost == pytest.approx(wide.predict(model.theta)["J"], rel=1e-12)
    nominal = value_problem(WIDEN, model.gp, SETTINGS.compile, SCENARIO.steps, 1.0)
    assert rec.widening["after"] == pytest.approx(nominal.predict(model.theta)["J"], rel=1e-12)
    out = capsys.readouterr().out
    assert (f"the search found a swing-up, predicted at {rec.widening['before']:.2f} from N(mu0, 1 S0) (at most "
            f"0.45 x {SCENARIO.steps}); it is searched again from N(mu0, 2 S0), starting there") in out
    # not solved, so the next trial searches from S0 and widens its own swing-up; once one is solved, the wider
    # search goes on, judged by the executed policy's cost from S0 (its widening's after, not its cost from 2 S0)
    assert not rec.solved and run.trials[k + 1].widening["from_swing_up"]
    solved = next(r for r in run.trials[k:] if r.solved)
    assert solved.widening["from_swing_up"] and solved.index < len(run.trials) - 1
    after = run.trials[solved.index + 1]
    assert after.search_spread == 2.0 and "from_swing_up" not in after.widening
    assert f"trial {solved.index} having been solved, predicted at {solved.widening['after']:.2f}" in out
    with pytest.raises(ValueError, match="from its own swing-up"):
        widening_costs(tmp_path / "widen", k)


def test_a_wider_search_that_drops_the_swing_up_in_its_trial_executes_the_swing_up(tmp_path, monkeypatch):
    plain = learn(WIDEN, SETTINGS, tmp_path / "plain", log=None)
    monkeypatch.setattr(Scenario, "keeps_swing_up", lambda self, before, after, steps: False)
    run = learn(WIDEN.replace(widen_swing_up=True), SETTINGS, tmp_path / "dropped", log=None)
    k = next(r.index for r in run.trials if r.widening is not None)
    assert run.trials[k].widening["from_swing_up"] and not run.trials[k].widening["kept"]
    # the trial executes the swing-up from S0: the plain run's trial, with both searches counted
    np.testing.assert_array_equal(run.trajectories[k].states, plain.trajectories[k].states)
    assert (run.trials[k].search_spread, run.trials[k].predicted_cost) == (1.0, plain.trials[k].predicted_cost)
    assert run.trials[k].search_iterations > plain.trials[k].search_iterations
