"""The robust criterion: every learned trial's policy judged over fresh rollouts, without touching the run's draws."""

import json
import sys

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings, learn
from pilco_casadi.learning.evaluation import evaluation_generator, is_robust, success_rate
from pilco_casadi.learning.learner import Learner, TrialRecord
from pilco_casadi.learning.objective import horizon_structure
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from pilco_casadi.learning.settings import EvaluationSettings
from pilco_casadi.moments.horizon import controller_function

# a short pendulum run: two learned trials of 2 s (about 3 s in all)
SCENARIO = get_scenario("pendulum").replace(centres=10, duration_s=2.0)
SEARCH = PolicySearchSettings(max_iter=20, max_time_s=1e4)


def test_the_evaluation_leaves_the_runs_own_trials_bit_for_bit_the_same_and_records_each_policys_rate(tmp_path):
    plain = learn(SCENARIO, LearnSettings(seed=7, trials=2, search=SEARCH), tmp_path / "plain", log=None)
    judged = learn(SCENARIO, LearnSettings(seed=7, trials=2, search=SEARCH, evaluation=EvaluationSettings(rollouts=4)),
                   tmp_path / "judged", log=None)
    for a, b in zip(plain.trajectories, judged.trajectories, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.observed, b.observed)
        np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(plain.theta, judged.theta)
    assert [t.experience_s for t in plain.trials] == [t.experience_s for t in judged.trials]  # not experience
    assert [t.success_rate for t in plain.trials] == [None, None, None]
    assert judged.trials[0].success_rate is None  # a random trial has no policy to judge
    # each learned trial's rate is that of its own policy over the run's evaluation Generator, made afresh
    structure = horizon_structure(SCENARIO, 1)
    for rec in judged.trials[1:]:
        theta = np.load(tmp_path / "judged" / f"prediction_{rec.index:02d}.npz")["theta"]
        policy = controller_function(structure, theta, SCENARIO.u_max)
        assert rec.success_rate == success_rate(SCENARIO, policy, evaluation_generator(7), 4).rate
        assert rec.evaluation_wall_s > 0
    from pilco_casadi.plotting import plot_run  # the run's pictures include its success against experience

    assert plot_run(tmp_path / "judged")[-1] == tmp_path / "judged" / "success_rate.png"
    assert (tmp_path / "plain" / "success_rate.png") not in plot_run(tmp_path / "plain")
    summary = json.loads((tmp_path / "judged" / "summary.json").read_text())
    assert summary["evaluation_rollouts"] == 4
    assert summary["robust"] is (judged.experience_to_robust_s is not None)
    assert summary["success_rate"] == judged.trials[-1].success_rate or summary["robust"]
    assert summary["final_success_rate"] == judged.trials[-1].success_rate
    assert json.loads((tmp_path / "plain" / "summary.json").read_text())["success_rate"] is None


def _learned(index, solved, rate):
    return TrialRecord(index=index, kind="learned", steps=20, experience_s=2.0 * (index + 1), actual_cost=5.0,
                       predicted_cost=5.0, solved=solved, success_rate=rate)


@pytest.mark.parametrize("rollouts, solved, rate, stops", [
    (0, True, None, True),     # without evaluation: the first solved trial, as before
    (0, False, None, False),
    (20, True, 0.85, False),   # a lucky trial whose policy fails in 3 of 20 fresh rollouts goes on
    (20, False, 0.9, True),    # a robust policy stops the run even when its own trial was unlucky
    (20, True, 1.0, True),
])
def test_stop_when_solved_waits_for_a_robust_policy_when_the_run_evaluates_its_policies(rollouts, solved, rate, stops):
    settings = LearnSettings(stop_when_solved=True, evaluation=EvaluationSettings(rollouts=rollouts))
    with Learner(SCENARIO, settings, None, log=None) as learner:
        reason = learner._stop_when_solved(_learned(3, solved, rate))
    assert (reason is not None) is stops
    if stops and rollouts:
        assert f"success {rate:.2f} over 20 fresh rollouts" in reason


def test_experience_to_robust_is_that_of_the_first_learned_trial_whose_policy_is_robust():
    from pilco_casadi.learning.learner import LearningResult

    trials = [_learned(1, True, 0.3), _learned(2, False, 0.9), _learned(3, True, 1.0)]
    result = LearningResult(SCENARIO, trials, [], np.zeros(1), None, None, 0.0)
    assert result.experience_to_solve_s == 4.0 and result.experience_to_robust_s == 6.0
    assert is_robust(0.9) and not is_robust(0.85) and not is_robust(None)


def test_evaluation_settings_refuse_what_is_not_a_number_of_rollouts():
    for bad in (-1, 2.5, True, "20", None):
        with pytest.raises(ValueError, match="evaluation.rollouts"):
            EvaluationSettings(rollouts=bad)
    assert LearnSettings().evaluation.rollouts == 0  # off in the paper's Algorithm 1
    # a checkpoint written before the setting existed reads as a run without evaluation
    old = LearnSettings().to_dict()
    del old["evaluation"]
    assert LearnSettings.from_dict(old).evaluation.rollouts == 0
    assert LearnSettings.from_dict(LearnSettings(evaluation=EvaluationSettings(20)).to_dict()).evaluation.rollouts == 20


def test_the_learn_command_judges_every_policy_over_20_rollouts_unless_told_otherwise():
    from pilco_casadi.cli import _learn_settings, build_parser

    def settings(*options):
        return _learn_settings(build_parser().parse_args(["learn", "pendulum", *options]))[1]

    default = settings("--stop-when-solved")
    assert (default.evaluation.rollouts, default.starts.n, default.stop_when_solved) == (20, 1, True)
    plain = settings("--evaluate", "0", "--starts", "3")  # the paper's criterion, with three searches per trial
    assert (plain.evaluation.rollouts, plain.starts.n) == (0, 3)
    for bad, name in ((["--evaluate", "-1"], "evaluation.rollouts"), (["--starts", "0"], "starts.n")):
        with pytest.raises(ValueError, match=name):
            settings(*bad)


@pytest.mark.parametrize("stop_rate, rate, stops", [
    (1.0, 0.95, False),  # 19 of 20 is robust, but not every rollout
    (1.0, 1.0, True),
    (0.95, 0.95, True),
    (0.5, 0.55, True),   # a rate below the robust one stops a run too, at a policy that is not robust
    (0.5, 0.45, False),
])
def test_stop_rate_is_the_success_at_which_stop_when_solved_stops(stop_rate, rate, stops):
    settings = LearnSettings(stop_when_solved=True, evaluation=EvaluationSettings(rollouts=20), stop_rate=stop_rate)
    with Learner(SCENARIO, settings, None, log=None) as learner:
        reason = learner._stop_when_solved(_learned(3, False, rate))
    assert (reason is not None) is stops
    if stops:
        assert f"reached the stop rate {stop_rate:g}: success {rate:.2f} over 20 fresh rollouts" in reason


def test_the_stop_rate_decides_where_a_run_stops_and_nothing_before_it(capsys):
    # pendulum seed 0, 10 rollouts per policy: a robust policy in trial 3 (one BLAS thread: 0.0, 0.0, 0.9, 0.9
    # over the four learned trials), none that solves all 10
    scenario = get_scenario("pendulum").replace(centres=10)
    search = PolicySearchSettings(max_iter=30, max_time_s=1e4)

    def run(stop_rate):
        return learn(scenario, LearnSettings(seed=0, trials=4, search=search, stop_when_solved=True,
                                             evaluation=EvaluationSettings(rollouts=10), stop_rate=stop_rate),
                     None, log=sys.stdout)

    robust, every = run(0.9), run(1.0)
    rates = [t.success_rate for t in every.trials]
    first = next(i for i, r in enumerate(rates) if r is not None and r >= 0.9)
    assert 1.0 not in rates and first < len(rates) - 1  # the premise: the strict run goes on past a robust policy
    assert len(every.trials) == 5 and every.stop_reason is None
    assert len(robust.trials) == first + 1 and "is robust" in robust.stop_reason
    for a, b in zip(robust.trajectories, every.trajectories, strict=False):  # the same run up to its stop
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
    # what counts as robust does not move with the stop rate
    assert robust.experience_to_robust_s == every.experience_to_robust_s == every.trials[first].experience_s
    out = capsys.readouterr().out
    assert "no policy at the stop rate 1" in out


def test_the_stop_rate_is_a_success_rate_and_old_runs_stop_at_a_robust_policy():
    for bad in (0, 0.0, -0.1, 1.5, float("nan"), True, "1", None):
        with pytest.raises(ValueError, match="stop_rate"):
            LearnSettings(stop_rate=bad)
    assert LearnSettings().stop_rate == 0.9
    old = LearnSettings().to_dict()
    del old["stop_rate"]  # a checkpoint written before the setting existed
    assert LearnSettings.from_dict(old).stop_rate == 0.9
    assert LearnSettings.from_dict(LearnSettings(stop_rate=1).to_dict()).stop_rate == 1.0


def test_the_learn_command_takes_a_stop_rate_with_stop_when_solved_only():
    from pilco_casadi.cli import _learn_settings, build_parser

    def settings(*options):
        return _learn_settings(build_parser().parse_args(["learn", "pendulum", *options]))[1]

    assert settings("--stop-when-solved").stop_rate == 0.9
    assert settings("--stop-when-solved", "--stop-rate", "1").stop_rate == 1.0
    with pytest.raises(ValueError, match="--stop-rate 1: .*give --stop-when-solved too"):
        settings("--stop-rate", "1")
    with pytest.raises(ValueError, match="--stop-rate 0.0: stop_rate: expected a success rate in"):
        settings("--stop-when-solved", "--stop-rate", "0")
    for without in (["--evaluate", "0"], ["--controller", "mpc"]):  # no policy is judged: the first solved trial
        with pytest.raises(ValueError, match=f"--stop-rate 1: .*and {' '.join(without)} evaluates no policy"):
            settings("--stop-when-solved", "--stop-rate", "1", *without)
    # the stop is the command's, as --stop-when-solved is: not a default of a scenario
    with pytest.raises(ValueError, match="learn_defaults.stop_rate: not a default of a scenario"):
        SCENARIO.replace(learn_defaults={"stop_rate": 1.0})
