"""A scenario's own defaults of the learn command (``Scenario.learn_defaults``): where they apply, where they do
not, what an option does to them, and how bad ones are refused."""

from __future__ import annotations

import json

import pytest

from pilco_casadi.cli import _learn_settings, _scenario_defaults_line, build_parser, learn_defaults
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning import LearnSettings
from pilco_casadi.learning.scenarios import SCENARIOS, Scenario, get_scenario, load_scenario
from pilco_casadi.sweep import SweepSpec, parse_settings

TOML = """
name = "my-pendulum"
fmu = "pendulum"
state = ["theta", "dtheta"]
action = ["u"]
angles = [0]
dt = 0.1
duration_s = 2.0
mu0 = [0.0, 0.0]
S0 = [0.01, 0.01]
u_max = [2.5]
[cost]
width = 0.5
"""


def _learn(*options):
    args = build_parser().parse_args(["learn", *options])
    return args, *_learn_settings(args)


OWN_DEFAULTS = {"cartpole-hardware": {"starts.n": 2},
                "cartpole": {"stall.compete_limit": 2, "stall.compete_close": 0.25}}


def test_the_hardware_cartpole_searches_twice_per_trial_and_the_cartpole_limits_competing_searches():
    assert {name: get_scenario(name).learn_defaults for name in SCENARIOS} == {
        name: OWN_DEFAULTS.get(name, {}) for name in SCENARIOS}


def test_the_cartpole_learns_with_its_compete_limit_and_its_option_replaces_it():
    _, _, cartpole = _learn("cartpole")
    assert (cartpole.stall.mode, cartpole.stall.compete_limit, cartpole.stall.compete_close) == ("compete", 2, 0.25)
    _, _, unlimited = _learn("cartpole", "--compete-limit", "0")
    assert (unlimited.stall.compete_limit, unlimited.stall.compete_close) == (0, 0.25)
    _, _, closer = _learn("cartpole", "--compete-close", "0.15")
    assert (closer.stall.compete_limit, closer.stall.compete_close) == (2, 0.15)
    with pytest.raises(InvalidArgumentError, match="--compete-close -1"):
        _learn("cartpole", "--compete-close", "-1")
    assert learn_defaults(scenario=get_scenario("cartpole-track")).stall.compete_limit == 0


def test_the_learn_command_takes_them_unless_an_option_says_otherwise():
    _, _, hardware = _learn("cartpole-hardware")
    assert hardware.starts.n == 2
    assert hardware == learn_defaults(scenario=get_scenario("cartpole-hardware"))
    assert _learn("cartpole-hardware", "--starts", "1")[2].starts.n == 1
    assert _learn("cartpole-hardware", "--starts", "3")[2].starts.n == 3
    # nothing else changes, and a scenario without defaults of its own gets the command's
    assert LearnSettings.from_dict({**hardware.to_dict(), "starts": {"n": 1, "perturbation": 0.1}}) == \
        _learn("cartpole-hardware", "--starts", "1")[2]
    assert _learn("pendulum")[2] == learn_defaults() and _learn("pendulum")[2].starts.n == 1


def test_the_learn_command_names_the_defaults_in_force():
    args, scenario, settings = _learn("cartpole-hardware")
    assert _scenario_defaults_line(args, scenario, settings) == (
        "cartpole-hardware: the scenario's learn defaults starts.n=2 (--starts to change)")
    tol = scenario.replace(learn_defaults={"search.tol": 1e-6, "stall.compete_limit": 3})
    assert _scenario_defaults_line(args, tol, learn_defaults(scenario=tol)) == (
        "cartpole-hardware: the scenario's learn defaults search.tol=1e-06 (no option of this command changes it; "
        "--set in a sweep does), stall.compete_limit=3 (--compete-limit to change)")
    args, scenario, settings = _learn("cartpole-hardware", "--starts", "1")
    assert _scenario_defaults_line(args, scenario, settings) is None
    args, scenario, settings = _learn("cartpole")
    assert _scenario_defaults_line(args, scenario, settings) == (
        "cartpole: the scenario's learn defaults stall.compete_limit=2 (--compete-limit to change), "
        "stall.compete_close=0.25 (--compete-close to change)")
    args, scenario, settings = _learn("pendulum")
    assert _scenario_defaults_line(args, scenario, settings) is None


@pytest.mark.parametrize("options, reason", [
    (["--stall-mode", "restart"], "stall.mode = 'restart' (no search on a stall competes)"),
    (["--stall-trials", "0"], "stall.trials = 0 (no search is made on a stall)"),
])
def test_the_line_says_where_the_cartpoles_limit_changes_nothing(options, reason):
    args, scenario, settings = _learn("cartpole", *options)
    assert _scenario_defaults_line(args, scenario, settings) == (
        f"cartpole: the scenario's learn defaults stall.compete_limit=2 (no effect with {reason}), "
        f"stall.compete_close=0.25 (no effect with {reason})")
    args, scenario, settings = _learn("cartpole", "--compete-limit", "0")
    assert _scenario_defaults_line(args, scenario, settings) == (
        "cartpole: the scenario's learn defaults stall.compete_close=0.25 (no effect with stall.compete_limit = 0 "
        "(no limit))")


def test_a_limit_or_share_given_where_it_changes_nothing_is_refused():
    with pytest.raises(InvalidArgumentError, match=r"--compete-close 0\.3: changes nothing with stall.compete_limit "
                       r"= 0 \(no limit\); give --compete-limit L too"):
        _learn("pendulum", "--compete-close", "0.3")
    with pytest.raises(InvalidArgumentError, match="--compete-limit 2: changes nothing with stall.mode = 'restart'"):
        _learn("pendulum", "--stall-mode", "restart", "--compete-limit", "2")
    with pytest.raises(InvalidArgumentError, match="--compete-close 0.3: changes nothing with stall.trials = 0 "
                       r"\(no search is made on a stall\); drop it, or change that"):
        _learn("cartpole", "--stall-trials", "0", "--compete-close", "0.3")
    with pytest.raises(InvalidArgumentError, match="--compete-close 0.3: changes nothing with stall.mode = 'restart' "
                       r"\(no search on a stall competes\); drop it, or change that"):
        _learn("pendulum", "--stall-mode", "restart", "--compete-close", "0.3")
    # turning the limit off is always allowed, and a limit with its share is taken
    assert _learn("cartpole", "--stall-mode", "restart", "--compete-limit", "0")[2].stall.compete_limit == 0
    limited = _learn("pendulum", "--compete-limit", "3", "--compete-close", "0.3")[2].stall
    assert (limited.compete_limit, limited.compete_close, limited.limit_inactive()) == (3, 0.3, None)


def test_the_librarys_settings_ignore_them_and_a_run_stores_the_settings_they_gave():
    hw = get_scenario("cartpole-hardware")
    assert LearnSettings().starts.n == 1  # the library's settings are the paper's Algorithm 1
    assert "learn_defaults" not in hw.to_dict()  # a checkpoint stores the problem, the settings store the rest
    assert Scenario.from_dict(hw.to_dict()).learn_defaults == {}
    assert learn_defaults(scenario=hw).to_dict()["starts"]["n"] == 2


def test_a_sweep_takes_them_when_told_and_its_runs_equal_those_of_the_same_setting_given_by_hand(tmp_path):
    def run(**spec):
        return SweepSpec(["cartpole-hardware"], [3], out=tmp_path, base=learn_defaults(), **spec).runs[0]

    by_default = run(scenario_defaults=True)
    assert by_default.settings.starts.n == 2 and by_default.name == "cartpole-hardware-seed3"
    assert run().settings.starts.n == 1  # a SweepSpec of the library starts from its base alone
    by_hand = run(settings=parse_settings(["starts.n=2"]))
    # the same run: what benchmarks/learning.py measured with --set starts.n=2 is what the defaults give
    assert (by_default.settings.to_dict(), by_default.scenario.to_dict()) == (
        by_hand.settings.to_dict(), by_hand.scenario.to_dict())
    assert run(scenario_defaults=True, settings=parse_settings(["starts.n=1"])).settings.starts.n == 1
    assert SweepSpec(["cartpole-hardware"], [3], out=tmp_path, scenario_defaults=True).to_dict()[
        "scenario_defaults"] is True


def test_a_toml_scenario_gives_them_as_a_table_with_dotted_keys(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(TOML + '[learn_defaults]\nstarts.n = 2\n"search.max_iter" = 40\nstall = {trials = 0}\n')
    sc = load_scenario(path)
    assert sc.learn_defaults == {"starts.n": 2, "search.max_iter": 40, "stall.trials": 0}
    settings = learn_defaults(scenario=sc)
    assert (settings.starts.n, settings.search.max_iter, settings.stall.trials) == (2, 40, 0)


def test_a_bad_default_of_the_scenario_is_named_as_the_scenarios_even_beside_its_option():
    bad = get_scenario("pendulum").replace(learn_defaults={"search.max_iter": 0})
    with pytest.raises(InvalidArgumentError, match=r"^pendulum: learn_defaults\.search\.max_iter=0: max_iter"):
        learn_defaults(scenario=bad)


@pytest.mark.parametrize("table, message", [
    ('[learn_defaults]\nstarts.m = 2\n', r"^my-pendulum: learn_defaults\.starts\.m=2: unknown key of StartSettings"),
    ('[learn_defaults]\nstarts.n = 0\n', r"^my-pendulum: learn_defaults\.starts\.n=0: starts\.n: expected a "
                                         r"positive integer"),
    ('[learn_defaults]\nspeed = 2\n', r"^my-pendulum: learn_defaults\.speed=2: unknown key; known keys are"),
    ('[learn_defaults]\nsearch = 3\n', r"learn_defaults\.search=3: a branch of the settings, not a value"),
])
def test_a_bad_key_or_value_is_refused_by_the_command_naming_the_scenario_and_key(tmp_path, table, message):
    path = tmp_path / "s.toml"
    path.write_text(TOML + table)
    with pytest.raises(InvalidArgumentError, match=message) as info:
        _learn(str(path))
    assert "\n" not in str(info.value)
    with pytest.raises(InvalidArgumentError, match=message):
        SweepSpec([str(path)], [0], out=tmp_path / "sweep", scenario_defaults=True)


@pytest.mark.parametrize("value, message", [
    (2, r"^learn_defaults: expected a table of settings keys"),
    ({"seed": 3}, r"^learn_defaults\.seed: not a default of a scenario \(a run's seed is its own\)"),
    ({"client": "tcp://a:1"}, r"^learn_defaults\.client: not a default of a scenario"),
    ({"starts": {"n": 2}, "starts.n": 3}, r"^learn_defaults\.starts\.n: given twice"),
    ({"starts.": 2}, r"^learn_defaults: expected keys of the settings such as starts\.n, got 'starts\.'"),
    ({"search.max_iter": float("nan")}, r"^learn_defaults\.search\.max_iter: expected a number, text"),
    ({"starts.n": object()}, r"^learn_defaults\.starts\.n: expected a number, text"),
])
def test_a_scenario_refuses_what_cannot_be_a_default_when_it_is_made(value, message):
    with pytest.raises(InvalidArgumentError, match=message):
        get_scenario("pendulum").replace(learn_defaults=value)


def test_numpy_values_are_stored_as_plain_json():
    import numpy as np

    sc = get_scenario("pendulum").replace(learn_defaults={"starts.n": np.int64(2), "b": np.array([1.0])})
    assert json.dumps(sc.learn_defaults) == '{"starts.n": 2, "b": [1.0]}'



def test_a_sweep_refuses_to_set_the_table_itself(tmp_path):
    for option in ("learn_defaults={}", "scenario.learn_defaults={}"):
        with pytest.raises(InvalidArgumentError, match=r"learn_defaults=\{\}: a scenario's defaults of the settings; "
                                                       r"give the settings themselves"):
            SweepSpec(["pendulum"], [0], parse_settings([option]), tmp_path)


def test_gp_mpc_on_the_hardware_cartpole_makes_no_second_search_and_a_sweep_is_told_so(tmp_path):
    _, _, mpc = _learn("cartpole-hardware", "--controller", "mpc")
    assert (mpc.controller, mpc.starts.n, mpc.handover.mode) == ("mpc", 1, "off")
    with pytest.raises(InvalidArgumentError, match=r"^starts\.n: expected 1 with GP-MPC .*--set starts\.n=1"):
        _learn("cartpole-hardware", "--controller", "mpc", "--starts", "2")
    with pytest.raises(InvalidArgumentError, match=r"starts\.n: expected 1 with GP-MPC .*--set starts\.n=1"):
        SweepSpec(["cartpole-hardware"], [0], parse_settings(["controller=mpc", "handover.mode=off"]), tmp_path,
                  base=learn_defaults(), scenario_defaults=True)
    (run,) = SweepSpec(["cartpole-hardware"], [0], parse_settings(["controller=mpc", "handover.mode=off",
                                                                    "starts.n=1"]), tmp_path, base=learn_defaults(),
                       scenario_defaults=True).runs
    assert (run.settings.controller, run.settings.starts.n) == ("mpc", 1)


def test_a_run_made_before_the_defaults_is_resumed_with_its_own_options_and_the_refusal_says_so(tmp_path, capsys):
    from pilco_casadi.cli import main

    out = str(tmp_path / "old")
    assert main(["learn", "cartpole-hardware", "--starts", "1", "--trials", "0", "--out", out]) == 0
    assert main(["learn", "cartpole-hardware", "--trials", "0", "--resume", out]) == 2
    err = capsys.readouterr().err
    assert "settings.starts.n: saved 1, now 2. cartpole-hardware's learn defaults (starts.n=2) differ from the " \
           f"run's, made before them: give them as the run had them (--starts 1), or --resume {out} alone" in err
    # a refusal that has nothing to do with the defaults has no such hint
    assert main(["learn", "cartpole-hardware", "--starts", "1", "--trials", "0", "--max-iter", "7", "--resume",
                 out]) == 2
    assert "learn defaults" not in capsys.readouterr().err
    assert main(["learn", "cartpole-hardware", "--starts", "1", "--trials", "0", "--resume", out]) == 0
    assert main(["learn", "--resume", out]) == 0


def test_a_run_of_a_built_in_scenario_made_before_it_changed_is_resumed_alone_and_the_refusal_says_so(tmp_path,
                                                                                                     capsys):
    import json

    from pilco_casadi.cli import main

    out = tmp_path / "old"
    assert main(["learn", "cartpole-hardware", "--trials", "0", "--out", str(out)]) == 0
    ck = json.loads((out / "checkpoint.json").read_text())
    # as a run made before the scenario's wider search waited for a swing-up
    del ck["scenario"]["solved_spread_cost"], ck["scenario"]["widen_swing_up"]
    (out / "checkpoint.json").write_text(json.dumps(ck))
    (out / "manifest.json").unlink()  # a folder of hand-edited files is read unverified
    assert main(["learn", "cartpole-hardware", "--trials", "0", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "scenario.solved_spread_cost: saved None, now 0.5; scenario.widen_swing_up: saved False, now True. The " \
           "built-in cartpole-hardware differs from the run's " \
           f"scenario, made before it changed: --resume {out} alone continues the run" in err
    # another scenario, or an option that changes the scenario, is the user's difference: no such hint
    assert main(["learn", "cartpole-hardware", "--trials", "0", "--centres", "30", "--resume", str(out)]) == 2
    assert main(["learn", "cartpole", "--trials", "0", "--resume", str(out)]) == 2
    assert "The built-in" not in capsys.readouterr().err
    assert main(["learn", "--resume", str(out)]) == 0


def test_a_cartpole_run_made_before_its_compete_limit_is_resumed_with_the_limit_off(tmp_path, capsys):
    import json

    from pilco_casadi.cli import main

    out = tmp_path / "old"
    assert main(["learn", "cartpole", "--trials", "0", "--out", str(out)]) == 0
    ck = json.loads((out / "checkpoint.json").read_text())
    ck["settings"]["stall"].update(compete_limit=0, compete_close=0.15)  # as a run made before the limit
    (out / "checkpoint.json").write_text(json.dumps(ck))
    (out / "manifest.json").unlink()  # a folder of hand-edited files is read unverified
    assert main(["learn", "cartpole", "--trials", "0", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    # the share changes nothing without a limit, so the hint gives the run's limit alone
    assert "Differences: settings.stall.compete_close: saved 0.15, now 0.25; settings.stall.compete_limit: saved " \
           "0, now 2. cartpole's learn defaults (stall.compete_limit=2, stall.compete_close=0.25) differ from the " \
           f"run's, made before them: give them as the run had them (--compete-limit 0), or --resume {out} alone" in err
    assert main(["learn", "cartpole", "--trials", "0", "--compete-limit", "0", "--resume", str(out)]) == 0
    assert main(["learn", "--resume", str(out)]) == 0
    # with a limit on either side, the share is compared
    assert main(["learn", "cartpole", "--trials", "0", "--compete-limit", "2", "--resume", str(out)]) == 2
    assert "settings.stall.compete_close: saved 0.15, now 0.25" in capsys.readouterr().err
