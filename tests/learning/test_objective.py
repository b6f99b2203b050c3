"""The policy-search problem of a learned trial: the exploration schedule of eq. 5, and the start distribution
its prediction begins from."""

import numpy as np
import pytest

from pilco_casadi.gp import fit_dynamics_model
from pilco_casadi.learning.objective import exploration_weight, value_problem
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.moments.compiled import CompileSettings


def test_exploration_weight_goes_linearly_from_b0_to_zero():
    assert [exploration_weight(i, 5, -0.2) for i in range(5)] == pytest.approx([-0.2, -0.15, -0.1, -0.05, 0.0])
    assert exploration_weight(0, 1, -0.2) == 0.0
    with pytest.raises(ValueError, match="trial"):
        exploration_weight(5, 5, -0.2)


def test_a_start_spread_k_predicts_as_the_scenario_with_k_times_its_start_covariance():
    sc = get_scenario("pendulum").replace(duration_s=0.5)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(12, 4))
    Y = 0.1 * np.sin(X[:, :2]) + 0.01 * rng.normal(size=(12, 2))
    gp = fit_dynamics_model(X, Y, None)
    off = CompileSettings(enabled=False)
    theta = 0.1 * rng.normal(size=value_problem(sc, gp, off).structure.n_theta)
    wide = value_problem(sc.replace(start_spread=4.0), gp, off).predict(theta)
    same = value_problem(sc.replace(S0=4.0 * sc.S0), gp, off).predict(theta)
    plain = value_problem(sc, gp, off).predict(theta)
    assert wide["J"] == same["J"] and np.array_equal(wide["S"], same["S"])
    np.testing.assert_array_equal(wide["S"][0][:sc.Dx, :sc.Dx], 4.0 * sc.S0)
    assert wide["J"] != plain["J"]
