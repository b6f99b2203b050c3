"""What benchmarks/learning.py reports of an entry: the policy its figures judge, with and without a stop rate."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("learning_benchmark", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(seed, first_robust, experience, final_robust, held_out):
    return {"seed": seed, "experience_to_robust_s": first_robust, "experience_s": experience,
            "final_robust": final_robust, "held_out_success_20": held_out, "wall_s": 30.0}


# seed 1: robust at 15 s and at the end (35 s); seed 2: robust at 20 s, not at the end (the run went on to its last
# trial at 45 s without solving every rollout, and its last policy is not robust); seed 3: never robust
RUNS = [_run(1, 15.0, 35.0, True, 1.0), _run(2, 20.0, 45.0, False, 0.5), _run(3, None, 45.0, False, 0.0)]


def test_a_run_of_the_learn_defaults_is_judged_at_its_first_robust_policy(bench):
    for stop_rate in (None, 0.9):
        assert [bench.judged_experience(r, stop_rate) for r in RUNS] == [15.0, 20.0, None]


def test_a_run_with_a_stop_rate_is_judged_by_the_policy_it_ends_with_after_all_its_experience(bench):
    for stop_rate in (1.0, 0.5):
        assert [bench.judged_experience(r, stop_rate) for r in RUNS] == [35.0, None, None]


def test_the_table_pool_and_targets_count_the_judged_policies(bench):
    data = {"plain": {"runs": RUNS}, "strict": {"runs": RUNS, "stop_rate": 1.0}}
    plain, strict = bench.table(["plain", "strict"], data).splitlines()[2:]
    assert "| 2/3 (not: 3) | 17.5 s (15-20) |" in plain
    assert "| 1/3 (not: 2, 3) | 35 s (35-35) |" in strict
    assert "3 runs (seeds 1-3): 2 robust, 1 of them at least 0.95 held out" in bench.pooled(["plain"], data)
    assert "1 robust, 1 of them at least 0.95 held out" in bench.pooled(["strict"], data)
    assert "median experience to robust 35 s" in bench.pooled(["strict"], data)
    measured = bench.targets_of("cartpole", RUNS, 1.0)["measured"]
    assert measured["robust"] == "1/3" and measured["median_experience_s"] == 35.0 and measured["min_success"] == 1.0
    assert bench.targets_of("cartpole", RUNS)["measured"]["min_success"] == 0.5


def _trials(*rates):
    """A random trial, then learned trials of 2.5 s with these success rates."""
    return [{"kind": "random", "experience_s": 2.5, "success_rate": None}] + [
        {"kind": "learned", "experience_s": 2.5 * (k + 2), "success_rate": r} for k, r in enumerate(rates)]


def test_the_stopping_points_are_the_trials_that_a_run_with_some_stop_rate_would_stop_at(bench):
    assert bench.stopping_points(_trials(0.0, 0.9, 0.85, 0.9, 0.95, 0.95, 1.0)) == [2, 5, 7]
    assert bench.stopping_points(_trials(0.5, 0.85)) == []


def test_a_stop_rate_entry_seen_at_a_lower_rate_is_the_run_that_stopped_there(bench):
    strict = [
        {**_run(1, 5.0, 17.5, True, 1.0), "trials": _trials(0.9, 0.95, 1.0), "held_out_at": {"1": 0.8, "2": 0.9,
                                                                                               "3": 1.0}},
        {**_run(2, None, 10.0, False, 0.5), "trials": _trials(0.5, 0.85, 0.3), "held_out_at": {}},
    ]
    data = {"strict": {"runs": strict, "stop_rate": 1.0}, "plain": {"runs": RUNS}}
    at_robust, at_95 = bench.stop_view(data, 0.9), bench.stop_view(data, 0.95)
    assert at_robust["plain"] is data["plain"]
    # seed 2 never reached 0.9: it ran to its end either way, judged by its final policy (not robust, 0.5 held out)
    assert [(r["experience_to_robust_s"], r["held_out_success_20"]) for r in at_robust["strict"]["runs"]] == [
        (5.0, 0.8), (None, 0.5)]
    assert [(r["experience_to_robust_s"], r["held_out_success_20"]) for r in at_95["strict"]["runs"]] == [
        (7.5, 0.9), (None, 0.5)]
    ended_robust = {**strict[0], "trials": _trials(0.9, 0.95, 0.9), "held_out_at": {"1": 0.8, "2": 0.9}}
    assert bench.stop_view({"e": {"runs": [ended_robust], "stop_rate": 1.0}}, 1.0)["e"]["runs"][0][
        "experience_to_robust_s"] == 17.5  # never at 1.0, but its final policy is robust: after all of the run
    assert "| 1/2 (not: 2) | 7.5 s (7.5-7.5) | 0.9, 0.5 |" in bench.table(["strict"], at_95)
    assert "held-out success of the policies judged (at the stop viewed)" in bench.table(["strict"], at_95)
    assert "held-out success of the final policies |" in bench.table(["strict"], data)
    assert bench.stop_view(data, 1.0)["strict"]["runs"][0]["held_out_success_20"] == 1.0
    assert data["strict"]["runs"][0]["held_out_success_20"] == 1.0  # the data themselves are left as they are
    assert bench.stop_view({"e": {"runs": strict, "stop_rate": 0.95}}, 1.0)["e"]["stop_rate"] == 0.95  # not higher


def test_the_targets_of_an_entry_seen_at_a_lower_rate_are_judged_on_the_runs_so_viewed(bench):
    # five runs of 20 of 20 at the end; at 0.9 each stopped at 5 s, one of them with 0.8 held out
    runs = [{**_run(s, None, 17.5, True, 1.0), "trials": _trials(0.9, 1.0),
             "held_out_at": {"1": 0.8 if s == 1 else 1.0, "2": 1.0}} for s in range(1, 6)]
    target = bench.TARGETS["cartpole"]
    entry = {"runs": runs, "stop_rate": 1.0, "targets": bench.targets_against(target, runs, 1.0)}
    assert entry["targets"]["met"]["min_success"] and not entry["targets"]["met"]["median_experience_s"]
    viewed = bench.stop_view({"e": entry}, 0.9)["e"]["targets"]
    assert viewed["measured"]["min_success"] == 0.8 and viewed["measured"]["median_experience_s"] == 5.0
    assert not viewed["met"]["min_success"] and viewed["met"]["median_experience_s"]
    assert "| min_success |" in bench.table(["e"], bench.stop_view({"e": entry}, 0.9))


def test_the_held_out_policies_are_rebuilt_only_where_the_run_went_on_past_them(bench):
    class Run:  # a run whose folder is never read: its only stopping point is its final policy, or it has none
        seed, scenario, run_dir = 1, None, None

    assert bench.held_out_at(Run(), _trials(0.5, 0.95), 0.8) == {"2": 0.8}
    assert bench.held_out_at(Run(), _trials(0.5, 0.85), 0.8) == {}
