"""Scenarios are data: the built-ins carry the paper's settings, TOML files are validated key by key."""

import json
import math

import numpy as np
import pytest

from pilco_casadi.learning.scenarios import SCENARIOS, Scenario, get_scenario, immediate_cost, load_scenario


def test_builtin_scenarios_carry_the_paper_settings():
    cp = get_scenario("cartpole")
    assert (cp.dt, cp.steps, cp.u_max.tolist()) == (0.1, 40, [10.0])
    np.testing.assert_allclose(cp.S0, 0.01 * np.eye(4))
    pb = get_scenario("pendubot")
    assert (pb.dt, pb.steps, pb.u_max.tolist(), pb.b0) == (0.075, 40, [3.5], -0.2)
    assert (pb.random_trials, pb.trials) == (1, 40)  # J and N of the reference implementation
    np.testing.assert_allclose(np.diag(pb.S0), [0.01**2, 0.01**2, 0.1**2, 0.1**2])
    dp = get_scenario("double-pendulum")
    assert (dp.U, dp.steps, dp.u_max.tolist()) == (2, 30, [2.0, 2.0])
    pe = get_scenario("pendulum")
    assert (pe.steps, pe.u_max.tolist()) == (40, [2.5])
    # GP input sizes of the paper: cart-pole 5 state features + 1 action, pendubot 6 + 1
    assert len(cp.gp_inputs) + cp.U == 6 and len(pb.gp_inputs) + pb.U == 7
    # the paper's objective everywhere but the cart-pole's search, which predicts from 2 S0 (a measured choice)
    assert {name: get_scenario(name).start_spread for name in SCENARIOS} == {
        name: 2.0 if name == "cartpole" else 1.0 for name in SCENARIOS}


def test_the_hardware_cartpole_carries_the_papers_hardware_settings():
    # section B of the paper: pole about 0.125 m, 10 Hz, cost width 0.07 m, |u| <= 10 N, two random trials of
    # 2.5 s, trials of 2.5 s; the masses and the friction are those of a Quanser IP02 cart (see its docstring)
    hw = get_scenario("cartpole-hardware")
    assert (hw.dt, hw.duration_s, hw.steps, hw.u_max.tolist(), hw.random_trials) == (0.1, 2.5, 25, [10.0], 2)
    assert hw.parameters == {"m_cart": 0.57, "m_pole": 0.0472, "l": 0.125, "b": 4.3}
    # the search predicts from S0 until a trial is solved, then from 2 S0 (measured: the README)
    assert (hw.start_spread, hw.solved_start_spread) == (1.0, 2.0)
    x, theta = 0.05, 2.8
    tip = np.array([x + 0.125 * math.sin(theta), -0.125 * math.cos(theta)])
    d2 = np.sum((tip - np.array([0.0, 0.125])) ** 2)
    state = np.array([[x, 0.0, theta, 0.0]])
    assert immediate_cost(hw, state)[0] == pytest.approx(1 - math.exp(-d2 / (2 * 0.07**2)), rel=1e-12)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_a_scenario_comes_back_from_its_dictionary(name):
    sc = get_scenario(name)
    back = Scenario.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert back.to_dict() == sc.to_dict() and isinstance(back.S0, np.ndarray)
    with pytest.raises(ValueError, match="unknown keys.*'width'"):
        Scenario.from_dict({**sc.to_dict(), "width": 0.5})
    with pytest.raises(ValueError, match=r"missing keys \['dt'\]"):
        Scenario.from_dict({k: v for k, v in sc.to_dict().items() if k != "dt"})


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_immediate_cost_is_zero_at_the_target_and_near_one_hanging(name):
    sc = get_scenario(name)
    target_state = sc.cost_target[: sc.Dx]
    assert immediate_cost(sc, target_state[None])[0] == pytest.approx(0.0, abs=1e-15)
    assert immediate_cost(sc, sc.mu0[None])[0] > 0.9


def test_cartpole_cost_is_the_tip_distance_with_width_quarter_metre():
    sc = get_scenario("cartpole")
    x, theta = 0.3, 2.0
    tip = np.array([x + 0.5 * math.sin(theta), -0.5 * math.cos(theta)])
    d2 = np.sum((tip - np.array([0.0, 0.5])) ** 2)
    assert immediate_cost(sc, np.array([[x, 1.0, theta, -2.0]]))[0] == pytest.approx(1 - math.exp(-d2 / (2 * 0.25**2)))


def test_pendubot_cost_is_the_outer_tip_distance_with_width_half_metre():
    sc = get_scenario("pendubot")
    th1, th2 = 2.5, 3.5
    tip = np.array([0.6 * math.sin(th1) + 0.6 * math.sin(th2), -0.6 * math.cos(th1) - 0.6 * math.cos(th2)])
    d2 = np.sum((tip - np.array([0.0, 1.2])) ** 2)
    assert immediate_cost(sc, np.array([[th1, th2, 0.3, 0.1]]))[0] == pytest.approx(1 - math.exp(-d2 / (2 * 0.5**2)))


TOML = """
name = "my-pendulum"
fmu = "plant.fmu"
state = ["phi", "omega"]
action = ["tau"]
angles = [0]
dt = 0.1
duration_s = 2.0
mu0 = [0.0, 0.0]
S0 = [0.01, 0.01]
u_max = [2.5]
gp_inputs = [1, 2, 3]
policy_inputs = [1, 2, 3]
[cost]
target = [3.141592653589793, 0.0, 0.0, -1.0]
tip = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
width = 0.5
"""


def test_a_toml_scenario_reads_like_the_builtin(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(TOML)
    sc = load_scenario(path)
    assert sc.fmu == str(tmp_path / "plant.fmu")
    assert sc.steps == 20 and sc.state == ["phi", "omega"]
    ref = get_scenario("pendulum")
    np.testing.assert_allclose(sc.cost_W, ref.cost_W)
    assert get_scenario(str(path)).name == "my-pendulum"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: 'colour = "red"\n' + t, "unknown keys \\['colour'\\]"),
        (lambda t: t.replace('dt = 0.1\n', ''), "missing keys \\['dt'\\]"),
        (lambda t: t.replace("width = 0.5", "width = 0.5\nradius = 1"), "unknown keys in \\[cost\\]"),
        (lambda t: t.replace("mu0 = [0.0, 0.0]", "mu0 = [0.0]"), "mu0: expected shape \\(2,\\), got \\(1,\\)"),
        (lambda t: t.replace("angles = [0]", "angles = [5]"), "angles: expected indices in \\[0, 2\\)"),
        (lambda t: t.replace("u_max = [2.5]", "u_max = [-1.0]"), "u_max: expected positive"),
        (lambda t: t.replace("S0 = [0.01, 0.01]", "S0 = [[1.0, 2.0], [2.0, 1.0]]"),
         "S0: expected a positive semi-definite"),
        (lambda t: t.replace("dt = 0.1", "dt = 0.0"), "dt: expected a positive"),
        (lambda t: t.replace("[cost]", 'policy = "mlp"\n[cost]'), "policy: expected one of \\['linear', 'rbf'\\]"),
        (lambda t: t.replace("width = 0.5", 'width = 0.5\nkind = "huber"'), "cost_kind: expected one of"),
    ],
)
def test_bad_scenario_files_raise_naming_the_key(tmp_path, edit, message):
    path = tmp_path / "s.toml"
    path.write_text(edit(TOML))
    with pytest.raises(ValueError, match=message):
        load_scenario(path)


def test_unknown_scenario_name_lists_the_builtins():
    with pytest.raises(ValueError, match="cartpole"):
        get_scenario("acrobot")


def test_state_parameters_of_a_toml_scenario_reach_the_plant(tmp_path, monkeypatch):
    path = tmp_path / "s.toml"
    path.write_text(TOML.replace('[cost]', '[state_parameters]\nphi = "phi0"\nomega = "omega0"\n[cost]'))
    sc = load_scenario(path)
    assert sc.state_parameters == {"phi": "phi0", "omega": "omega0"}
    seen = {}

    class FakePlant:
        def __init__(self, *args, **kwargs):
            seen.update(kwargs)

    import pilco_casadi.plants.plant
    from pilco_casadi.learning.scenarios import open_plant

    monkeypatch.setattr(pilco_casadi.plants.plant, "FMUPlant", FakePlant)
    open_plant(sc)
    assert seen["state_parameters"] == {"phi": "phi0", "omega": "omega0"}


# The tip-distance costs of the built-ins as they were written by hand before the models carried their
# geometry (Cm and z* per plant, the (sin, cos) columns placed in the augmented state, angles upright):
# the cost arrays built from the models' geometry must equal them to the last bit.
HAND_WRITTEN_TIP_COSTS = {
    "cartpole": ([[1.0, 0.5, 0.0], [0.0, 0.0, 0.5]], [0.0, 0.0, -1.0], 0.25, 6, [0, 4, 5], {2: math.pi}),
    "cartpole-hardware": ([[1.0, 0.125, 0.0], [0.0, 0.0, 0.125]], [0.0, 0.0, -1.0], 0.07, 6, [0, 4, 5],
                          {2: math.pi}),
    "cartpole-track": ([[1.0, 0.5, 0.0], [0.0, 0.0, 0.5]], [0.0, 0.0, -1.0], 0.25, 6, [0, 4, 5], {2: math.pi}),
    "pendulum": ([[1.0, 0.0], [0.0, 1.0]], [0.0, -1.0], 0.5, 4, [2, 3], {0: math.pi}),
    "pendubot": ([[0.6, 0.0, 0.6, 0.0], [0.0, 0.6, 0.0, 0.6]], [0.0, -1.0, 0.0, -1.0], 0.5, 8, [4, 5, 6, 7],
                 {0: math.pi, 1: math.pi}),
    "double-pendulum": ([[0.6, 0.0, 0.6, 0.0], [0.0, 0.6, 0.0, 0.6]], [0.0, -1.0, 0.0, -1.0], 0.5, 8,
                        [4, 5, 6, 7], {0: math.pi, 1: math.pi}),
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_builtin_costs_from_the_model_geometry_equal_the_hand_written_ones_bit_for_bit(name):
    from pilco_casadi.moments import costs

    Cm, z_target, width, dim, index, angles = HAND_WRITTEN_TIP_COSTS[name]
    target = costs.embed_target(z_target, dim, index)
    for i, value in angles.items():
        target[i] = value
    sc = get_scenario(name)
    assert np.array_equal(sc.cost_W, costs.tip_distance_W(Cm, width, dim, index))
    assert np.array_equal(sc.cost_target, target)


def test_solved_rule_defaults_are_the_module_constants():
    from pilco_casadi.learning.scenarios import SOLVED_COST, SOLVED_WINDOW_S

    assert (SOLVED_COST, SOLVED_WINDOW_S) == (0.1, 1.0)
    sc = get_scenario("pendulum")
    assert (sc.solved_cost, sc.solved_window_s) == (SOLVED_COST, SOLVED_WINDOW_S)


BUILTIN_TOML = """
name = "cartpole-long-pole"
fmu = "cartpole"
state = ["x", "dx", "theta", "dtheta"]
action = ["u"]
angles = [2]
dt = 0.1
duration_s = 4.0
mu0 = [0.0, 0.0, 0.0, 0.0]
S0 = [0.01, 0.01, 0.01, 0.01]
u_max = [10.0]
[cost]
width = 0.25
"""


def test_a_toml_scenario_on_a_builtin_model_may_give_the_width_alone(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BUILTIN_TOML)
    sc, ref = load_scenario(path), get_scenario("cartpole")
    assert sc.fmu == "cartpole"
    assert np.array_equal(sc.cost_W, ref.cost_W) and np.array_equal(sc.cost_target, ref.cost_target)
    # the tip map follows the scenario's parameter values: a 0.8 m pole, tip distance from (0, 0.8)
    path.write_text(BUILTIN_TOML.replace("[cost]", "[parameters]\nl = 0.8\n[cost]"))
    long_pole = load_scenario(path)
    x, theta = 0.3, 2.0
    d2 = (x + 0.8 * math.sin(theta)) ** 2 + (-0.8 * math.cos(theta) - 0.8) ** 2
    got = immediate_cost(long_pole, np.array([[x, 0.0, theta, 0.0]]))[0]
    assert got == pytest.approx(1 - math.exp(-d2 / (2 * 0.25**2)), rel=1e-12)
    # a given target replaces the upright one
    path.write_text(BUILTIN_TOML + "target = [0.5, 0.0, 3.141592653589793, 0.0, 0.0, -1.0]\n")
    assert load_scenario(path).cost_target[0] == 0.5


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('fmu = "cartpole"', 'fmu = "plant.fmu"'),
         "needs 'target'.*'width' alone only with an fmu"),
        (lambda t: t.replace("angles = [2]", "angles = []"), "angles: expected the link angle 'theta'"),
        (lambda t: t.replace("[cost]", "[parameters]\nlength = 0.8\n[cost]"), "parameter overrides"),
    ],
)
def test_a_width_alone_needs_a_builtin_model_with_its_angles_and_parameters(tmp_path, edit, message):
    path = tmp_path / "s.toml"
    path.write_text(edit(BUILTIN_TOML))
    with pytest.raises(ValueError, match=message):
        load_scenario(path)


# -- values that were accepted but wrong, or ended in a traceback (issue 18) ----------------------------------

def _pendulum(**changes):
    return get_scenario("pendulum").replace(**changes)


@pytest.mark.parametrize(
    "changes, key",
    [
        (dict(b0=math.nan), "b0"), (dict(b0=math.inf), "b0"), (dict(b0=True), "b0"), (dict(b0="0.1"), "b0"),
        (dict(start_spread=0.0), "start_spread"), (dict(start_spread=-2.0), "start_spread"),
        (dict(start_spread=math.inf), "start_spread"), (dict(start_spread=True), "start_spread"),
        (dict(solved_cost=math.nan), "solved_cost"), (dict(solved_cost=0.0), "solved_cost"),
        (dict(solved_window_s=math.nan), "solved_window_s"), (dict(solved_window_s=-1.0), "solved_window_s"),
        (dict(dt=True), "dt"), (dict(dt="0.1"), "dt"), (dict(dt=1e-9), "dt"),
        (dict(duration_s=math.inf), "duration_s"), (dict(duration_s=True, dt=0.5), "duration_s"),
        (dict(fmu=5), "fmu"), (dict(fmu=""), "fmu"), (dict(fmu="plants/pendulum"), "fmu"),
        (dict(name=5), "name"), (dict(name="../elsewhere"), "name"), (dict(name=""), "name"),
        (dict(state="theta"), "state"), (dict(state=[1, 2]), "state"), (dict(state=["theta", "theta"]), "state"),
        (dict(action="u"), "action"), (dict(action=["theta"]), "action"),
        (dict(angles=[True]), "angles"), (dict(angles=["0"]), "angles"), (dict(policy_inputs=[]), "policy_inputs"),
        (dict(mu0=[True, False]), "mu0"), (dict(mu0=["0", "0"]), "mu0"), (dict(S0=[True, True]), "S0"),
        (dict(u_max=[True]), "u_max"),
        (dict(parameters={"m": math.nan}), "parameters.m"), (dict(parameters={"m": True}), "parameters.m"),
        (dict(parameters={"m": "1"}), "parameters.m"), (dict(parameters=[1.0]), "parameters"),
        (dict(state_parameters={"theta": "u"}), "state_parameters.theta"),  # the action, an input
        (dict(state_parameters={"theta": "dtheta"}), "state_parameters.theta"),  # a state variable
        (dict(parameters={"p": 1.0}, state_parameters={"theta": "p"}), "state_parameters.theta"),
        (dict(state_parameters={"theta": "p", "dtheta": "p"}), "state_parameters.dtheta"),
        (dict(state_parameters={"x": "p"}), "state_parameters"),
        (dict(state_parameters={"theta": 5}), "state_parameters.theta"),
        (dict(random_trials=True), "random_trials"), (dict(trials=2.0), "trials"), (dict(trials=math.nan), "trials"),
        (dict(noise_std=math.nan), "noise_std"), (dict(noise_std=math.inf), "noise_std"),
        (dict(policy=["rbf"]), "policy"),
    ],
)
def test_a_bad_scenario_value_is_refused_in_one_line_naming_its_key(changes, key):
    from pilco_casadi.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError) as info:
        _pendulum(**changes)
    message = str(info.value)
    assert message.startswith(f"{key}: ") and "\n" not in message, message


def test_too_many_steps_are_refused_before_anything_is_allocated():
    from pilco_casadi.learning.scenarios import MAX_STEPS

    with pytest.raises(ValueError, match=r"dt: .* makes 4e\+09 steps; a trial and its prediction horizon have at "
                                         rf"most {MAX_STEPS} steps"):
        _pendulum(dt=1e-9)
    assert _pendulum(dt=4.0 / MAX_STEPS).steps == MAX_STEPS  # the bound itself is allowed


def test_numpy_numbers_are_accepted_and_stored_as_plain_json_values():
    sc = _pendulum(dt=np.float32(0.1), duration_s=np.int64(4), trials=np.int64(3), centres=np.int32(7),
                   b0=np.float64(-0.1), noise_std=np.float32(0.02), angles=np.array([0]), mu0=np.zeros(2, np.float32),
                   parameters={"m": np.float32(1.0)}, start_spread=np.int64(2))
    back = Scenario.from_dict(json.loads(json.dumps(sc.to_dict())))
    assert (back.trials, back.centres, back.steps) == (3, 7, 40) and isinstance(back.trials, int)
    assert back.parameters == {"m": 1.0} and back.b0 == -0.1
    assert back.start_spread == 2.0 and type(back.start_spread) is float


def test_a_scenario_stored_before_the_start_spread_predicts_from_its_own_start_distribution():
    stored = _pendulum().to_dict()
    del stored["start_spread"]
    assert Scenario.from_dict(stored).start_spread == 1.0


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda t: t.replace("[cost]", "b0 = nan\n[cost]"), "b0"),
        (lambda t: t.replace("[cost]", "start_spread = 0\n[cost]"), "start_spread"),
        (lambda t: t.replace("[cost]", "solved_cost = nan\n[cost]"), "solved_cost"),
        (lambda t: t.replace("dt = 0.1", "dt = true"), "dt"),
        (lambda t: t.replace("dt = 0.1", 'dt = "0.1"'), "dt"),
        (lambda t: t.replace("dt = 0.1", "dt = 1e-9"), "dt"),
        (lambda t: t.replace('fmu = "plant.fmu"', "fmu = 5"), "fmu"),
        (lambda t: t.replace('state = ["phi", "omega"]', 'state = "theta"'), "state"),
        (lambda t: t.replace('state = ["phi", "omega"]', "state = 5"), "state"),
        (lambda t: t.replace("angles = [0]", "angles = [true]"), "angles"),
        (lambda t: t.replace("[cost]", '[state_parameters]\nphi = "tau"\n[cost]'), "state_parameters.phi"),
        (lambda t: t.replace("[cost]", '[state_parameters]\nphi = "omega"\n[cost]'), "state_parameters.phi"),
        (lambda t: t.replace("[cost]", '[parameters]\nphi0 = 1.0\n[state_parameters]\nphi = "phi0"\n[cost]'),
         "state_parameters.phi"),
        (lambda t: t.replace("[cost]", "[parameters]\nm = nan\n[cost]"), "parameters.m"),
        (lambda t: t.replace("[cost]", "parameters = 3\n[cost]"), "parameters"),
        (lambda t: t.replace("[cost]", "noise_std = inf\n[cost]"), "noise_std"),
        (lambda t: t.replace("[cost]", "trials = 2.5\n[cost]"), "trials"),
        (lambda t: t.replace("[cost]", "centres = true\n[cost]"), "centres"),
        (lambda t: t.replace("[cost]", "policy = 5\n[cost]"), "policy"),
        (lambda t: t.replace("width = 0.5", 'width = "0.5"'), "cost.width"),
        (lambda t: t.replace("width = 0.5", "width = nan"), "cost.width"),
        (lambda t: t.replace("width = 0.5", "width = 0.5\nkind = 5"), "cost_kind"),
        (lambda t: t.replace("target = [3.141592653589793, 0.0, 0.0, -1.0]", "target = [true, 0.0, 0.0, -1.0]"),
         "cost.target"),
        (lambda t: t.replace("width = 0.5", "width = 0.5\nW = 1"), "cost.W"),
        (lambda t: t.replace('tip = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]', 'tip = "x"'), "cost.tip"),
        (lambda t: t + "\n[[", "not a valid TOML file"),
    ],
)
def test_a_bad_toml_value_is_refused_in_one_line_naming_the_file_and_key(tmp_path, edit, key):
    from pilco_casadi.errors import InvalidArgumentError

    path = tmp_path / "s.toml"
    path.write_text(edit(TOML))
    with pytest.raises(InvalidArgumentError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}") and "\n" not in message, message
