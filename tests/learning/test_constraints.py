"""State constraints of a scenario: validated, read from TOML, refused when the start violates them, reported
on predictions and trajectories, and handed to the policy search as exact constraint Functions."""

import json

import numpy as np
import pytest

from pilco_casadi.errors import InfeasibleConstraintError, InvalidArgumentError
from pilco_casadi.learning.constraints import (
    StateConstraint,
    actual_violations,
    check_start,
    constraint_problem,
    constraint_sides,
    predicted_violation,
)
from pilco_casadi.learning.scenarios import TRACK_HALF_LENGTH_M, Scenario, get_scenario, load_scenario
from pilco_casadi.moments import chance
from tests.learning.test_scenarios import TOML


def test_cartpole_track_is_the_cartpole_with_its_cart_held_on_the_track_searched_from_s0_itself():
    track, free = get_scenario("cartpole-track"), get_scenario("cartpole")
    assert track.constraints == [StateConstraint("x", -TRACK_HALF_LENGTH_M, TRACK_HALF_LENGTH_M, 0.05)]
    d, f = track.to_dict(), free.to_dict()
    assert {k for k in d if d[k] != f[k]} == {"name", "constraints", "start_spread"}
    assert (track.start_spread, free.start_spread) == (1.0, 2.0)
    assert free.constraints == []


@pytest.mark.parametrize("kwargs, message", [
    (dict(state="x"), "expected 'lower', 'upper' or both"),
    (dict(state="x", lower=1.0, upper=0.5), "expected lower < upper"),
    (dict(state="x", upper=float("inf")), "upper: expected a finite number"),
    (dict(state="x", upper=1.0, delta=0.0), "delta: expected a probability"),
    (dict(state="x", upper=1.0, delta=1.5), "delta: expected a probability"),
    (dict(state="", upper=1.0), "expected a state variable name"),
])
def test_bad_constraints_are_refused_naming_the_field(kwargs, message):
    with pytest.raises(InvalidArgumentError, match=message):
        StateConstraint(**kwargs)


def test_a_scenario_names_its_constrained_states_and_keeps_them_through_its_dictionary():
    sc = get_scenario("cartpole").replace(constraints=[{"state": "dx", "upper": 2.0, "delta": 0.1},
                                                       StateConstraint("x", lower=-1.0)])
    assert sc.constraints == [StateConstraint("dx", None, 2.0, 0.1), StateConstraint("x", -1.0, None)]
    back = Scenario.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert back.constraints == sc.constraints and back.to_dict() == sc.to_dict()
    with pytest.raises(InvalidArgumentError, match=r"constraints\[0\]: state: expected one of"):
        get_scenario("cartpole").replace(constraints=[StateConstraint("y", upper=1.0)])
    with pytest.raises(InvalidArgumentError, match=r"constraints\[0\]: expected keys"):
        get_scenario("cartpole").replace(constraints=[{"state": "x", "upper": 1.0, "prob": 0.1}])


def test_a_toml_scenario_carries_constraint_tables(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(TOML.replace("[cost]", '[[constraints]]\nstate = "omega"\nlower = -8.0\nupper = 8.0\n'
                                 'delta = 0.02\n\n[cost]'))
    sc = load_scenario(path)
    assert sc.constraints == [StateConstraint("omega", -8.0, 8.0, 0.02)]
    path.write_text(TOML.replace("[cost]", '[[constraints]]\nstate = "omega"\n\n[cost]'))
    with pytest.raises(InvalidArgumentError, match="constraint omega: expected 'lower', 'upper' or both"):
        load_scenario(path)


def test_sides_margins_and_owners_of_the_constraints():
    cons = [StateConstraint("x", -0.5, 0.5, 0.05), StateConstraint("dx", upper=2.0, delta=0.05)]
    sides, bound, kappa, owner = constraint_sides(cons, ["x", "dx", "theta", "dtheta"])
    assert sides == ((0, -1), (0, 1), (1, 1)) and owner == [0, 0, 1]
    np.testing.assert_array_equal(bound, [-0.5, 0.5, 2.0])
    # an interval splits delta over its two tails, a single bound takes it whole
    np.testing.assert_allclose(kappa, [1.959964, 1.959964, 1.644854], rtol=1e-6)


def test_a_start_distribution_that_violates_a_constraint_is_refused_naming_it():
    state = ["x", "dx"]
    check_start([StateConstraint("x", -0.5, 0.5)], state, np.zeros(2), np.diag([0.1**2, 1.0]))  # 0.196 margin
    with pytest.raises(InfeasibleConstraintError, match=r"constraints\[1\]: the start distribution \(dx mean 0, "
                                                         r"std 1\) already violates dx <= 1"):
        check_start([StateConstraint("x", -0.5, 0.5), StateConstraint("dx", upper=1.0)], state, np.zeros(2),
                    np.diag([0.1**2, 1.0]))
    with pytest.raises(InfeasibleConstraintError, match="x mean 0.45"):  # the mean inside, its margin not
        check_start([StateConstraint("x", -0.5, 0.5)], state, np.array([0.45, 0.0]), np.diag([0.1**2, 1.0]))


def test_predicted_and_actual_violations():
    cons = [StateConstraint("x", -0.5, 0.5)]
    M = np.array([[0.0, 0.0], [0.5, 0.0], [-0.6, 0.0]])
    S = np.array([np.diag([0.01, 1.0])] * 3)
    p = predicted_violation(cons, ["x", "dx"], M, S)
    np.testing.assert_allclose(p[0], [2 * 0.0000002866516, 0.5, 0.841344746 + 0.0], rtol=1e-6, atol=1e-12)
    states = np.array([[0.0, 0.0], [0.51, 0.0], [-0.2, 9.0], [-0.5, 0.0], [-0.7, 0.0]])
    assert actual_violations(cons, ["x", "dx"], states) == 2  # a state on the bound is inside


def test_the_constraint_problem_of_a_model_evaluates_the_chance_function():
    from tests.moments.test_chance import _problem

    st, theta, fixed, _ = _problem()
    cons = [StateConstraint("x", -0.5, 0.5, 0.05)]
    cp = constraint_problem(cons, ["x", "dx", "theta", "dtheta"], st, fixed)
    assert cp.size == 2 * st.T and cp.owner == [0, 0]
    g, jac = cp.jacobian(theta)
    # the two Functions run different variants of the native pair kernel (value only, value with derivatives),
    # compiled with -O3 -march=native -ffast-math, each within 1e-12 relative of the MX graph
    # (compiled._PAIR_FLAGS): bit-equal on some machines, one rounding apart on others (this one)
    np.testing.assert_allclose(cp.values(theta), g, rtol=2e-12, atol=0)
    ref = chance.chance_constraint_function(st, ((0, -1), (0, 1)))(
        theta=theta, **fixed, bound=[-0.5, 0.5], kappa=[cons[0].kappa] * 2)
    np.testing.assert_allclose(g, np.asarray(ref["g"]).ravel(), rtol=1e-9)
    np.testing.assert_allclose(jac, np.asarray(ref["jac_g"]), rtol=1e-8, atol=1e-12)


def _constrained_linear_pendulum(tmp_path, bound):
    from tests.learning.test_learner import LINEAR_QUADRATIC_PENDULUM

    path = tmp_path / "linear.toml"
    path.write_text(LINEAR_QUADRATIC_PENDULUM)
    return load_scenario(path).replace(constraints=[StateConstraint("dtheta", -bound, bound, 0.05)])


def test_a_run_whose_start_violates_an_enforced_constraint_is_refused_before_any_trial(tmp_path):
    from pilco_casadi.learning import Learner, LearnSettings
    from pilco_casadi.learning.search import PolicySearchSettings

    sc = _constrained_linear_pendulum(tmp_path, 0.15)  # dtheta ~ N(0, 0.1^2) needs 0.196 of margin
    with pytest.raises(InfeasibleConstraintError, match=r"constraints\[0\]: the start distribution"):
        Learner(sc, LearnSettings(), tmp_path / "run", log=None)
    assert not (tmp_path / "run").exists()
    # when the search only monitors the constraints there is nothing to refuse
    Learner(sc, LearnSettings(search=PolicySearchSettings(constraints="monitor")), None, log=None).close()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["monitor", "enforce"])
def test_an_enforced_bound_holds_in_the_prediction_and_on_the_plant(tmp_path, mode):
    from pilco_casadi.learning import LearnSettings, learn
    from pilco_casadi.learning.search import PolicySearchSettings

    # the unconstrained linear policy swings the pendulum at up to 5.8 rad/s; the bound is 4 rad/s
    sc = _constrained_linear_pendulum(tmp_path, 4.0)
    settings = LearnSettings(seed=2, search=PolicySearchSettings(max_iter=30, constraints=mode))
    result = learn(sc, settings, tmp_path / "run", log=None)
    learned = [t for t in result.trials if t.kind == "learned"]
    assert [t.kind for t in result.trials] == ["random", "learned", "learned"]
    assert all(t.steps_outside is not None and t.predicted_outside_p is not None for t in learned)
    if mode == "monitor":  # the search ignores the bound: the policy leaves it, and the records say so
        assert all(t.predicted_outside_p > 0.5 and t.steps_outside > 0 for t in learned)
        assert not any("IPOPT" in t.search_message for t in learned)
        return
    for t in learned:
        assert "IPOPT with the constraints" in t.search_message and "no feasible point" not in t.search_message
        # feasible in the margin form: the tail mass of the two-sided bound is at most delta
        assert t.predicted_outside_p <= 0.05 and t.steps_outside == 0
        pred = np.load(tmp_path / "run" / f"prediction_{t.index:02d}.npz")
        S = pred["S"].reshape(2, sc.steps + 1, 2).transpose(1, 0, 2)
        p = predicted_violation(sc.constraints, sc.state, pred["M"], S)
        assert np.max(p[0, 1:]) == pytest.approx(t.predicted_outside_p, rel=1e-9)
    assert all(np.max(np.abs(tr.states[:, 1])) < 4.0 for tr in result.trajectories[1:])


def test_several_search_starts_are_refused_where_the_search_holds_constraints_or_gp_mpc_runs():
    from pilco_casadi.learning.learner import Learner
    from pilco_casadi.learning.settings import LearnSettings, StartSettings

    track = get_scenario("cartpole-track")
    with pytest.raises(InvalidArgumentError, match="starts.n: expected 1 with chance constraints held"):
        Learner(track, LearnSettings(starts=StartSettings(n=2)), None, log=None)
    with pytest.raises(InvalidArgumentError, match="starts.n: expected 1 with GP-MPC"):
        Learner(get_scenario("pendulum"), LearnSettings(starts=StartSettings(n=2), controller="mpc"), None, log=None)
