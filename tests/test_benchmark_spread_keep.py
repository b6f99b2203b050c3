"""What benchmarks/spread_keep.py says of finished runs: where ``Scenario.solved_spread_keep`` would change them."""

import json

import pytest

from pilco_casadi.learning import LearnSettings, learn, widening_costs
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from tests.benchmark_scripts import load_benchmark

# pendulum seed 0, four learned trials, trial 3 the first one solved: from N(mu0, 10 S0) trial 4's search ends at a
# policy predicted from S0 at 0.21 of the 40 steps (SCENARIO.steps) above trial 3's
# (tests/learning/test_solved_spread.py)
SCENARIO = get_scenario("pendulum").replace(centres=10, solved_start_spread=10.0)
SETTINGS = LearnSettings(seed=0, trials=4, search=PolicySearchSettings(max_iter=30, max_time_s=1e4))


@pytest.fixture()
def bench(monkeypatch, tmp_path):
    return load_benchmark("spread_keep", monkeypatch, tmp_path / "results")


def test_the_replay_names_the_first_trial_the_setting_searches_again_and_writes_its_rows(bench, tmp_path, capsys):
    folder = tmp_path / "runs" / "wide"
    learn(SCENARIO, SETTINGS, folder, log=None)
    assert bench.main([str(folder), "--keep", "0.1", "--key", "pendulum-seed0"]) == 0
    rows = json.loads((tmp_path / "results" / "spread_keep.json").read_text())["pendulum-seed0-keep0.1"]
    before, after, exact = widening_costs(folder, 4)
    assert exact and after - before > 0.1 * SCENARIO.steps
    assert rows == [{"run": "wide", "trials": 5, "changes_at": 4, "widened": [
        {"trial": 4, "before": round(before, 4), "after": round(after, 4),
         "rise_share": round((after - before) / SCENARIO.steps, 4), "success_rate": None, "kept": False,
         "exact": True}]}]
    assert "1 of 1 runs change with solved_spread_keep = 0.1: wide" in capsys.readouterr().out
    bench.main([str(folder), "--keep", "0.5", "--key", "pendulum-seed0"])  # a rise of 0.21 is kept under 0.5
    out = capsys.readouterr().out
    assert f"0 of 1 runs change with solved_spread_keep = 0.5; the searches kept rose by at most " \
        f"{rows[0]['widened'][0]['rise_share']:.3f} of the horizon" in out


def test_a_run_made_with_the_setting_or_a_bad_share_is_refused(bench, tmp_path):
    folder = tmp_path / "runs" / "kept"
    one = LearnSettings(seed=0, trials=1, search=SETTINGS.search)
    learn(SCENARIO.replace(solved_spread_keep=0.5), one, folder, log=None)
    with pytest.raises(SystemExit, match="made with solved_spread_keep already"):
        bench.main([str(folder), "--keep", "0.1", "--key", "k"])
    widened = tmp_path / "runs" / "widened"
    learn(SCENARIO.replace(solved_spread_cost=0.5, widen_swing_up=True), one, widened, log=None)
    with pytest.raises(SystemExit, match="widened its swing-ups within their trials"):
        bench.main([str(widened), "--keep", "0.1", "--key", "k"])
    plain = tmp_path / "runs" / "plain"
    learn(SCENARIO, one, plain, log=None)
    with pytest.raises(ValueError, match="solved_spread_keep"):
        bench.main([str(plain), "--keep", "1.5", "--key", "k"])
