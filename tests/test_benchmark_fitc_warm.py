"""What benchmarks/fitc_warm.py measures on a finished run: the run's own FITC training made again, bit for bit,
beside the warm start and the trainings capped at 50 iterations."""

import dataclasses
import json
import math

import pytest

from pilco_casadi.gp import fitc
from pilco_casadi.gp.selection import DynamicsModelSettings
from pilco_casadi.learning import LearnSettings, learn
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.learning.search import PolicySearchSettings
from tests.benchmark_scripts import load_benchmark

# the pendulum's 40 steps per trial exceed 30 points, so every learned trial's model is FITC (10 inducing inputs)
SCENARIO = get_scenario("pendulum").replace(centres=10)
MODEL = DynamicsModelSettings(max_full_points=30, sparse=fitc.SparseGPSettings(n_inducing=10, n_hyper=30, max_iter=20))
SETTINGS = LearnSettings(seed=0, trials=3, model=MODEL, search=PolicySearchSettings(max_iter=20, max_time_s=1e4))


@pytest.fixture()
def bench(monkeypatch, tmp_path):
    return load_benchmark("fitc_warm", monkeypatch, tmp_path / "results")


def test_the_default_start_trains_the_runs_own_fitc_models_again_bit_for_bit(bench, tmp_path):
    folder = tmp_path / "runs" / "fitc"
    learn(SCENARIO, SETTINGS, folder, log=None)
    assert bench.main([str(folder), "--trials", "2", "3"]) == 0
    entry = json.loads((tmp_path / "results" / "fitc_warm.json").read_text())["fitc"]
    assert [r["trial"] for r in entry["rows"]] == [2, 3] and [r["n"] for r in entry["rows"]] == [80, 120]
    for row in entry["rows"]:
        assert row["default_is_the_runs"] is True  # the learner's training, hyperparameters and inducing inputs
        for way in ("default", "default_50", "warm_150", "warm_50"):
            assert math.isfinite(row[way]["objective"]) and math.isfinite(row[way]["held_out_nlpd"])
            cap = {"default": MODEL.sparse.max_iter, "warm_150": MODEL.sparse.max_iter}.get(way, 50)  # the run's: 20
            assert 0 < row[way]["iterations"] <= cap


def test_a_run_trained_with_another_setting_is_not_its_default_training(bench, tmp_path):
    # a run whose models started warm: the default start is then not the run's own training
    folder = tmp_path / "runs" / "warm"
    warm = dataclasses.replace(MODEL, sparse=dataclasses.replace(MODEL.sparse, warm_inducing=True))
    learn(SCENARIO, dataclasses.replace(SETTINGS, model=warm), folder, log=None)
    assert bench.compare(folder, 2)["default_is_the_runs"] is False
