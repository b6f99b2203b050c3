"""The robust criterion: every learned trial's policy judged over fresh rollouts, without touching the run's draws."""

import json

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
