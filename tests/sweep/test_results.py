"""The pieces of a sweep's bookkeeping: the progress display, the result files and tables, the judging of a run's
policies, the recorded result of a finished run."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from pilco_casadi.learning import LearnSettings
from pilco_casadi.learning.learner import TrialRecord
from pilco_casadi.learning.scenarios import get_scenario
from pilco_casadi.sweep import Progress, RunJob, group_table, plot_success, read_result, run_table, write_csv
from pilco_casadi.sweep import task as task_module


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_counts_the_runs_and_shows_the_latest_trial_of_each_running_one():
    out = io.StringIO()
    p = Progress(["a", "b", "c", "d"], out, interval_s=1e9)
    p.skipped("d", "finished before")
    p.event({"run": "a", "kind": "start", "worker": "tcp://w1", "pid": 11, "resumed_from": 0})
    p.event({"run": "a", "kind": "trial", "line": "trial  2 (learned): actual cost 3.0"})  # within the interval
    p.event({"run": "b", "kind": "start", "worker": "tcp://w2", "pid": 12, "resumed_from": 3})
    assert p.counts() == {"done": 1, "running": 2, "failed": 0, "waiting": 1}
    lines = p.lines()
    assert lines[0].endswith("1/4 done, 2 running, 0 failed, 1 waiting")
    assert lines[1:] == ["  a: trial  2 (learned): actual cost 3.0 (tcp://w1 pid 11)",
                         "  b: resumed after 3 complete trial(s) (tcp://w2 pid 12)"]
    p.event({"run": "a", "kind": "done"})  # its result is on its way: not running any more
    p.done("a", "solved")
    p.failed("b", "CholeskyError")
    assert p.counts() == {"done": 2, "running": 0, "failed": 1, "waiting": 1}
    p.event({"run": "b", "kind": "trial", "line": "late"})  # an event after the end changes nothing
    assert p.counts()["failed"] == 1
    printed = out.getvalue().splitlines()
    assert sum(line.startswith("[sweep") for line in printed) == 4  # two starts, the end, the failure
    assert printed.index("  a: trial  2 (learned): actual cost 3.0 (tcp://w1 pid 11)") == 3  # shown with b's start
    # on a terminal the block is redrawn in place
    tty = _Terminal()
    q = Progress(["a"], tty)
    q.event({"run": "a", "kind": "start", "worker": "w", "pid": 1})
    q.done("a", "ok")
    assert "\x1b[2F\x1b[J" in tty.getvalue()  # up over the two lines of the block before


def _row(run, setting, seed, solve, robust, rate, status="done"):
    return {"run": run, "scenario": "pendulum", "setting": setting, "seed": seed, "status": status,
            "solved": solve is not None, "experience_to_solve_s": solve, "robust": robust is not None,
            "experience_to_robust_s": robust, "success_rate": rate, "trials": 5, "experience_s": 20.0,
            "wall_s": 10.0, "worker": "tcp://w", "attempts": 1}


def test_tables_csv_and_plot_of_success_against_experience(tmp_path):
    rows = [_row("a0", "default", 0, 8.0, 12.0, 0.95), _row("a1", "default", 1, 12.0, None, 0.5),
            _row("b0", "centres=12", 0, None, None, 0.0), _row("b1", "centres=12", 1, None, None, None, "failed")]
    table = run_table(rows)
    assert table.splitlines()[1].split()[:6] == ["a0", "done", "yes", "8.0", "12.0", "0.95"]
    groups = group_table(rows).splitlines()
    assert groups[1].split() == ["pendulum", "default", "2/2", "1/2", "10.0", "12.0", "0.72", "10"]
    assert groups[2].split()[:4] == ["pendulum", "centres=12", "0/2", "0/2"]
    write_csv(tmp_path / "sweep.csv", rows)
    lines = (tmp_path / "sweep.csv").read_text().splitlines()
    assert lines[0].split(",")[:6] == ["run", "scenario", "setting", "seed", "status", "solved"]
    assert lines[2].startswith("a1,pendulum,default,1,done,True,12.0,False,,0.5,")
    path = plot_success(tmp_path / "sweep.png", rows)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _record(index, kind="learned", solved=False):
    return TrialRecord(index=index, kind=kind, steps=20, experience_s=2.0 * (index + 1), actual_cost=10.0,
                       predicted_cost=None if kind == "random" else 9.0, solved=solved)


def test_the_policies_are_judged_in_order_until_one_is_robust_and_the_final_one_always(monkeypatch, tmp_path):
    sc = get_scenario("pendulum").replace(centres=4)
    rng = np.random.default_rng(0)
    theta_size = sc.policy_object().size
    for k in (1, 2, 3, 4):
        np.savez(tmp_path / f"prediction_{k:02d}.npz", theta=rng.normal(size=theta_size))
    rates = {1: 0.5, 2: 0.95, 3: 0.2, 4: 0.7}
    judged = []

    class Evaluation:
        def __init__(self, rate):
            self.rate = rate

    def fake_success_rate(scenario, policy, generator, n):
        k = len(judged) + 1 if len(judged) < 2 else 4
        judged.append((k, generator.bit_generator.state["state"]["state"], n))
        return Evaluation(rates[k])

    monkeypatch.setattr(task_module, "success_rate", fake_success_rate)
    job = RunJob("r", "default", 7, str(tmp_path), sc, LearnSettings(seed=7), rollouts=5)
    records = [_record(0, "random"), *[_record(k) for k in (1, 2, 3, 4)]]
    out = task_module._judge(job, tmp_path, records, None)
    assert out == {1: 0.5, 2: 0.95, 4: 0.7}  # trial 3 is not judged: trial 2 was robust already
    seeds = {state for _, state, _ in judged}
    assert len(seeds) == 1 and seeds == {np.random.default_rng(10_007).bit_generator.state["state"]["state"]}
    assert all(n == 5 for *_, n in judged)
    assert task_module._judge(RunJob("r", "d", 7, str(tmp_path), sc, LearnSettings(), rollouts=0), tmp_path,
                              records, None) == {}


def test_the_shorter_trials_of_a_horizon_curriculum_are_not_judged_but_a_final_one_is(monkeypatch, tmp_path):
    sc = get_scenario("pendulum").replace(centres=4, horizon_start_s=0.5)
    rng = np.random.default_rng(0)
    for k in (1, 2, 3, 4):
        np.savez(tmp_path / f"prediction_{k:02d}.npz", theta=rng.normal(size=sc.policy_object().size))
    judged = []

    class Evaluation:
        rate = 0.95

    def fake_success_rate(scenario, policy, generator, n):
        judged.append(policy)
        return Evaluation()

    monkeypatch.setattr(task_module, "success_rate", fake_success_rate)
    records = [_record(0, "random"), *[_record(k) for k in (1, 2, 3, 4)]]
    for rec, steps in zip(records[1:], (5, 10, sc.steps, 5), strict=True):
        rec.horizon_steps = steps  # the last as if the run ended before its horizon reached the scenario's
    job = RunJob("r", "default", 7, str(tmp_path), sc, LearnSettings(seed=7), rollouts=5)
    assert task_module._judge(job, tmp_path, records, "final") == {3: 0.95, 4: 0.95}
    assert judged[-1] == "final"  # the final policy is what the run gives, so it is judged whatever its horizon


def test_a_recorded_result_counts_only_for_the_same_scenario_settings_and_rollouts(tmp_path):
    sc = get_scenario("pendulum")
    job = RunJob("r", "default", 0, str(tmp_path), sc, LearnSettings(), rollouts=20)
    assert read_result(job) is None
    (tmp_path / task_module.RESULT_FILE).write_text(json.dumps({"identity": task_module._identity(job),
                                                                "row": {"run": "r", "status": "done"}}))
    assert read_result(job) == {"run": "r", "status": "done"}
    for other in (RunJob("r", "default", 0, str(tmp_path), sc.replace(centres=12), LearnSettings(), 20),
                  RunJob("r", "default", 0, str(tmp_path), sc, LearnSettings(trials=3), 20),
                  RunJob("r", "default", 0, str(tmp_path), sc, LearnSettings(), 5)):
        assert read_result(other) is None
    # a result recorded before a setting existed is the same run under the setting's default
    old = task_module._identity(job)
    del old["settings"]["stop_rate"], old["settings"]["stall"]["compete_limit"]
    (tmp_path / task_module.RESULT_FILE).write_text(json.dumps({"identity": old, "row": {"run": "r"}}))
    assert read_result(job) == {"run": "r"}
    stricter = RunJob("r", "default", 0, str(tmp_path), sc, LearnSettings(stop_rate=1.0), 20)
    assert read_result(stricter) is None
    (tmp_path / task_module.RESULT_FILE).write_text("{not json")
    assert read_result(job) is None


@pytest.mark.slow
def test_a_run_task_in_this_process_learns_judges_and_returns_its_recorded_row(tmp_path):
    sc = get_scenario("pendulum").replace(centres=10, duration_s=2.0)
    from pilco_casadi.learning.search import PolicySearchSettings

    st = LearnSettings(seed=2, trials=2, search=PolicySearchSettings(max_iter=20, max_time_s=1e4))
    job = RunJob("pendulum-seed2", "default", 2, str(tmp_path / "run"), sc, st, rollouts=2)
    row = task_module.run_task(job)
    assert (row["status"], row["trials"], row["attempts"], row["resumed_from"], row["worker"]) == (
        "done", 3, 1, 0, "local")
    assert set(row["success_rates"]) == {"1", "2"}  # the first learned trial's policy, then the final one
    assert row["wall_s"] <= row["task_wall_s"]
    again = task_module.run_task(job)  # finished: nothing runs, nothing is added
    assert again == row and len(json.loads((tmp_path / "run" / "sweep_attempts.json").read_text())) == 1
