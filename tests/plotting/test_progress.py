"""Specifications of the learning curve and the cost calibration pictures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from pilco_casadi import plotting as P
from tests.plotting.helpers import CARTPOLE_NAMES, FakeTrajectory, assert_png


def test_plot_learning_curve_places_trials_at_cumulative_experience(tmp_path: Path) -> None:
    trials = [
        P.TrialSummary(4.0, 38.0, random=True),
        P.TrialSummary(4.0, 36.0, 30.0, 2.0),
        {"duration": 4.0, "actual_cost": 20.0, "predicted_cost": 22.0, "predicted_cost_std": 3.0},
        P.TrialSummary(4.0, 9.0, 9.5, 1.0, solved=True),
    ]
    out = tmp_path / "learning_curve.png"
    fig = P.plot_learning_curve(trials, out)
    assert_png(out)
    (ax,) = fig.get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["actual cost"].get_xdata(), [4.0, 8.0, 12.0, 16.0])
    np.testing.assert_array_equal(lines["actual cost"].get_ydata(), [38.0, 36.0, 20.0, 9.0])
    np.testing.assert_array_equal(lines["predicted cost"].get_xdata(), [8.0, 12.0, 16.0])
    np.testing.assert_array_equal(lines["actual cost (random policy)"].get_xdata(), [4.0])
    np.testing.assert_array_equal(lines["solved"].get_xdata(), [16.0])
    assert "first solved after 16.0 s" in lines
    # error bars span +-2 std around the predicted cost
    (bars,) = [c for c in ax.containers if c.get_label() == "predicted ±2 std"]
    (bars,) = bars.lines[2]
    segs = np.array([s[:, 1] for s in bars.get_segments()])
    np.testing.assert_allclose(np.sort(segs, axis=1), [[26.0, 34.0], [16.0, 28.0], [7.5, 11.5]])


def test_plot_learning_curve_reads_trajectories_and_applies_the_solved_rule(cartpole_trial) -> None:
    tr = cartpole_trial

    def with_costs(c: np.ndarray) -> FakeTrajectory:
        return FakeTrajectory(tr.times, tr.states, tr.actions, c, CARTPOLE_NAMES, ["u"])

    low = np.where(np.arange(41) >= 30, 0.05, 0.9)  # below 0.1 on the whole last second, t in [3, 4]
    bumped = low.copy()
    bumped[35] = 0.11  # one step of the last second above 0.1
    edge = low.copy()
    edge[30] = 0.11  # the first sample of the last second, t = 3.0 s, counts
    fig = P.plot_learning_curve([with_costs(bumped), with_costs(edge), with_costs(low)])
    (ax,) = fig.get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_allclose(lines["actual cost"].get_xdata(), [4.0, 8.0, 12.0])
    # the actual cost sums the costs of samples 1..T, as the predicted sum over t = 1..T does
    np.testing.assert_allclose(lines["actual cost"].get_ydata(), [np.sum(bumped[1:]), np.sum(edge[1:]),
                                                                   np.sum(low[1:])])
    np.testing.assert_array_equal(lines["solved"].get_xdata(), [12.0])


def test_plot_learning_curve_takes_the_solved_rule_of_the_scenario(cartpole_trial) -> None:
    import inspect

    from pilco_casadi.learning.scenarios import SOLVED_COST, SOLVED_WINDOW_S

    tr = cartpole_trial
    low = np.where(np.arange(41) >= 30, 0.05, 0.9)
    bumped = low.copy()
    bumped[35] = 0.11  # above 0.1 but below 0.2, 0.5 s before the end
    early = low.copy()
    early[33] = 0.5  # 0.7 s before the end: inside a 1 s window, outside a 0.5 s one
    trials = [FakeTrajectory(tr.times, tr.states, tr.actions, c, CARTPOLE_NAMES, ["u"]) for c in (bumped, early)]

    def solved_at(**rule) -> list[float]:
        (ax,) = P.plot_learning_curve(trials, **rule).get_axes()
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        return list(lines["solved"].get_xdata()) if "solved" in lines else []

    assert solved_at() == []
    assert solved_at(solved_cost=0.2) == [4.0]
    assert solved_at(solved_window_s=0.5) == [8.0]
    assert solved_at(solved_cost=0.2, solved_window_s=0.5) == [4.0, 8.0]
    # the defaults are the Scenario's, from one place
    params = inspect.signature(P.plot_learning_curve).parameters
    assert params["solved_cost"].default is SOLVED_COST and params["solved_window_s"].default is SOLVED_WINDOW_S
    with pytest.raises(ValueError, match="solved_window_s: expected a positive finite number"):
        P.plot_learning_curve(trials, solved_window_s=0.0)


def test_plot_learning_curve_reads_learner_records_with_cumulative_experience() -> None:
    # the fields of the learning loop's trial records (dataclasses.asdict), experience already summed
    records = [
        {"index": 0, "kind": "random", "steps": 40, "experience_s": 4.0, "actual_cost": 39.0,
         "predicted_cost": None, "solved": False},
        {"index": 1, "kind": "learned", "steps": 40, "experience_s": 8.0, "actual_cost": 30.0,
         "predicted_cost": 25.0, "solved": False},
        {"index": 2, "kind": "learned", "steps": 25, "experience_s": 10.5, "actual_cost": 5.0,
         "predicted_cost": 6.0, "solved": True},
    ]
    fig = P.plot_learning_curve(records)
    (ax,) = fig.get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["actual cost"].get_xdata(), [4.0, 8.0, 10.5])
    np.testing.assert_array_equal(lines["actual cost (random policy)"].get_xdata(), [4.0])
    np.testing.assert_array_equal(lines["predicted cost"].get_ydata(), [25.0, 6.0])
    assert "first solved after 10.5 s" in lines
    assert not ax.containers  # no error bars without predicted_cost_std
    with pytest.raises(ValueError, match=r"trials\[1\].experience_s: expected more than the previous total 4 s"):
        P.plot_learning_curve([records[0], {**records[1], "experience_s": 3.0}])


def test_plot_learning_curve_rings_the_shorter_trials_of_a_horizon_curriculum() -> None:
    records = [{"kind": "random", "experience_s": 4.0, "actual_cost": 39.0, "horizon_steps": None},
               {"kind": "learned", "experience_s": 6.0, "actual_cost": 15.0, "horizon_steps": 20},
               {"kind": "learned", "experience_s": 9.0, "actual_cost": 22.0, "horizon_steps": 30},
               {"kind": "learned", "experience_s": 13.0, "actual_cost": 8.0, "horizon_steps": 40},
               {"kind": "learned", "experience_s": 17.0, "actual_cost": 5.0, "horizon_steps": 40}]
    (ax,) = P.plot_learning_curve(records).get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["shorter horizon (20, 30 of 40 steps)"].get_xdata(), [6.0, 9.0])
    (ax,) = P.plot_learning_curve([{**r, "horizon_steps": None} for r in records]).get_axes()
    assert not any(ln.get_label().startswith("shorter") for ln in ax.get_lines())  # one horizon: nothing ringed


def test_plot_learning_curve_rejects_empty_and_incomplete_trials() -> None:
    with pytest.raises(ValueError, match="trials: expected at least one trial"):
        P.plot_learning_curve([])
    with pytest.raises(ValueError, match=r"trials\[0\]: expected a duration"):
        P.plot_learning_curve([{"actual_cost": 1.0}])
    with pytest.raises(ValueError, match=r"trials\[1\]: expected actual_cost"):
        P.plot_learning_curve([P.TrialSummary(4.0, 1.0), {"duration": 4.0}])
    with pytest.raises(ValueError, match=r"trials\[0\].duration: expected a positive"):
        P.plot_learning_curve([{"duration": 0.0, "actual_cost": 1.0}])
    with pytest.raises(ValueError, match=r"trials\[0\].predicted_cost_std"):
        P.plot_learning_curve([{"duration": 1.0, "actual_cost": 1.0, "predicted_cost": 1.0,
                                "predicted_cost_std": -1.0}])


# --------------------------------------------------------------------------------------------------
# cost calibration
# --------------------------------------------------------------------------------------------------


def test_calibration_coverage_matches_gaussian_probabilities_by_monte_carlo(rng: np.random.Generator) -> None:
    n = 20_000
    mean = rng.uniform(0.0, 1.0, n)
    std = rng.uniform(0.01, 0.2, n)
    actual = mean + std * rng.standard_normal(n)
    # a calibrated model: P(|Z| <= 2) = erf(2 / sqrt 2); a model claiming half the true spread:
    # P(|Z| <= 1) = erf(1 / sqrt 2). Tolerance: 4 binomial standard errors sqrt(p (1 - p) / n).
    for k_claim, scale in ((2.0, 1.0), (2.0, 0.5), (1.0, 1.0)):
        p = math.erf(k_claim * scale / math.sqrt(2.0))
        se = math.sqrt(p * (1.0 - p) / n)
        got = P.calibration_coverage(mean, scale * std, actual, k=k_claim)
        assert abs(got - p) < 4.0 * se, (got, p, se)


def test_plot_cost_calibration_draws_band_mean_and_actual(tmp_path: Path, rng: np.random.Generator) -> None:
    t = 0.1 * np.arange(1, 41)
    mean = 0.9 / (1.0 + np.exp(3.0 * (t - 2.0))) + 0.05
    std = 0.05 + 0.05 * mean
    actual = mean + std * rng.standard_normal(40)
    out = tmp_path / "calibration.png"
    fig = P.plot_cost_calibration(mean, std, actual, out, times=t)
    assert_png(out)
    (ax,) = fig.get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["predicted mean"].get_ydata(), mean)
    np.testing.assert_array_equal(lines["actual"].get_ydata(), actual)
    np.testing.assert_array_equal(lines["actual"].get_xdata(), t)
    (band,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert band.get_paths()[0].vertices[:, 1].max() == pytest.approx(np.max(mean + 2 * std), rel=1e-12)
    inside = int(np.sum(np.abs(actual - mean) <= 2 * std))
    assert f"{100 * inside / 40:.0f}% of 40 steps inside ±2 std" in ax.get_title()
    assert ax.get_xlabel() == "time (s)" and ax.get_ylabel() == "immediate cost"


def test_plot_cost_calibration_rejects_mismatched_and_negative_inputs() -> None:
    m = np.full(10, 0.5)
    with pytest.raises(ValueError, match=r"actual: expected shape \(10,\), got \(9,\)"):
        P.plot_cost_calibration(m, np.full(10, 0.1), np.zeros(9))
    with pytest.raises(ValueError, match=r"predicted_std: expected shape \(10,\)"):
        P.plot_cost_calibration(m, np.full((10, 1), 0.1), m)
    with pytest.raises(ValueError, match="predicted_std: expected non-negative"):
        P.plot_cost_calibration(m, np.full(10, -0.1), m)
    with pytest.raises(ValueError, match=r"times: expected shape \(10,\)"):
        P.plot_cost_calibration(m, np.full(10, 0.1), m, times=np.arange(11.0))


def test_plot_success_rate_places_judged_policies_at_their_experience_and_marks_the_first_robust(
        tmp_path: Path) -> None:
    trials = [
        {"kind": "random", "experience_s": 3.0, "success_rate": None},
        {"kind": "learned", "experience_s": 6.0, "success_rate": 0.0, "handover": {"used": False, "reason": "x"}},
        {"kind": "learned", "experience_s": 9.0, "success_rate": 0.45, "handover": {"used": True}},
        {"kind": "learned", "experience_s": 12.0, "success_rate": 0.95, "handover": {"used": True}},
        {"kind": "learned", "experience_s": 15.0, "success_rate": 1.0},
    ]
    out = tmp_path / "success.png"
    fig = P.plot_success_rate(trials, out)
    assert_png(out)
    (ax,) = fig.get_axes()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["success over fresh rollouts"].get_xdata(), [6.0, 9.0, 12.0, 15.0])
    np.testing.assert_array_equal(lines["success over fresh rollouts"].get_ydata(), [0.0, 0.45, 0.95, 1.0])
    np.testing.assert_array_equal(lines["with the LQR hand-over"].get_xdata(), [9.0, 12.0])
    np.testing.assert_array_equal(lines["searched policy alone"].get_xdata(), [6.0, 15.0])
    np.testing.assert_array_equal(lines["first robust after 12.0 s"].get_xdata(), [12.0, 12.0])
    np.testing.assert_array_equal(lines["robust (>= 0.9)"].get_ydata(), [0.9, 0.9])


def test_plot_success_rate_says_when_no_policy_was_judged() -> None:
    from pilco_casadi.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError, match="--evaluate"):
        P.plot_success_rate([{"experience_s": 3.0, "success_rate": None}])
