"""What benchmarks/spread_cost.py says of finished runs: where ``Scenario.solved_spread_cost`` would change them."""

import json

import pytest

from pilco_casadi.learning import LearnSettings, learn
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from tests.benchmark_scripts import load_benchmark

# pendulum seed 0, four learned trials: trial 3, the first one solved, is predicted at 0.433 of its 40 steps and
# starts the wider search (tests/learning/test_solved_spread.py)
SCENARIO = get_scenario("pendulum").replace(centres=10, solved_start_spread=2.0)
SETTINGS = LearnSettings(seed=0, trials=4, search=PolicySearchSettings(max_iter=30, max_time_s=1e4))


@pytest.fixture()
def bench(monkeypatch, tmp_path):
    return load_benchmark("spread_cost", monkeypatch, tmp_path / "results")


def test_the_replay_names_the_trial_after_a_widening_the_rule_does_not_make(bench, tmp_path, capsys):
    folder = tmp_path / "runs" / "wide"
    run = learn(SCENARIO, SETTINGS, folder, log=None)
    first = next(r for r in run.trials if r.kind == "learned" and r.solved)
    share = round(first.predicted_cost / SCENARIO.steps, 4)
    assert first.index == 3 and 0.42 < share < 0.5  # the premise
    assert bench.main([str(folder), "--cost", "0.42", "--key", "pendulum-seed0"]) == 0
    rows = json.loads((tmp_path / "results" / "spread_cost.json").read_text())["pendulum-seed0-cost0.42"]
    assert rows == [{"run": "wide", "trials": 5, "widened_at": 3, "predicted_share": share, "success_rate": None,
                     "rule_widens": False, "changes_at": 4}]
    assert "1 of 1 runs change with solved_spread_cost = 0.42: wide" in capsys.readouterr().out
    bench.main([str(folder), "--cost", "0.5", "--key", "pendulum-seed0"])
    rows = json.loads((tmp_path / "results" / "spread_cost.json").read_text())["pendulum-seed0-cost0.5"]
    assert (rows[0]["rule_widens"], rows[0]["changes_at"]) == (True, None)
    assert "0 of 1 runs change with solved_spread_cost = 0.5" in capsys.readouterr().out


def test_a_run_made_with_the_rule_without_a_wider_search_or_a_bad_share_is_refused(bench, tmp_path):
    one = LearnSettings(seed=0, trials=1, search=SETTINGS.search)
    made = tmp_path / "runs" / "made"
    learn(SCENARIO.replace(solved_spread_cost=0.5), one, made, log=None)
    with pytest.raises(SystemExit, match="made with solved_spread_cost already"):
        bench.main([str(made), "--cost", "0.5", "--key", "k"])
    narrow = tmp_path / "runs" / "narrow"
    learn(SCENARIO.replace(solved_start_spread=None), one, narrow, log=None)
    with pytest.raises(SystemExit, match="no wider search"):
        bench.main([str(narrow), "--cost", "0.5", "--key", "k"])
    plain = tmp_path / "runs" / "plain"
    learn(SCENARIO, one, plain, log=None)
    with pytest.raises(ValueError, match="solved_spread_cost"):
        bench.main([str(plain), "--cost", "1.5", "--key", "k"])
