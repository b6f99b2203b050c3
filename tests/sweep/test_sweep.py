"""Sweeps end to end on Dask: runs equal to the same runs made alone with `pilco-casadi learn`, a worker killed with
SIGKILL, the whole sweep killed and started again, a cluster of separately started workers.

Every sweep here runs one short pendulum scenario (2 s trials, 10 centres, 1 random and 6 learned trials, 60
iterations per search: 2-4 s per run) from a TOML file, so `pilco-casadi learn` and `pilco-casadi sweep` read the
same scenario. No time cap can cut a search short (600 s against well under a second), so the runs are
deterministic and equal bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pilco_casadi.learning import checkpoint as ckpt

REPO = Path(__file__).resolve().parents[2]
SCENARIO = """
name = "pendulum-short"
fmu = "pendulum"
state = ["theta", "dtheta"]
action = ["u"]
angles = [0]
dt = 0.1
duration_s = 2.0
mu0 = [0.0, 0.0]
S0 = [0.01, 0.01]
u_max = [2.5]
gp_inputs = [1, 2, 3]
policy_inputs = [1, 2, 3]
centres = 10
trials = 6
[cost]
width = 0.5
"""
SEEDS = (0, 1, 2, 3)
SWEEP_OPTIONS = ["--set", "search.max_iter=60", "--rollouts", "3"]


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pilco_casadi.cli", *args], capture_output=True, text=True,
                          timeout=kw.pop("timeout", 300), cwd=kw.pop("cwd", REPO), **kw)


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "pendulum_short.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def alone(scenario_file, tmp_path_factory) -> dict[int, Path]:
    """The runs made one by one with `pilco-casadi learn`, two at a time."""
    root = tmp_path_factory.mktemp("alone")
    runs = {seed: root / f"seed{seed}" for seed in SEEDS}
    for pair in (SEEDS[:2], SEEDS[2:]):
        procs = [subprocess.Popen([sys.executable, "-m", "pilco_casadi.cli", "learn", str(scenario_file), "--seed",
                                   str(seed), "--max-iter", "60", "--out", str(runs[seed])], cwd=REPO,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for seed in pair]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err[-2000:]
    return runs


def assert_same_run(run: Path, reference: Path) -> None:
    """Trials bit for bit: every trajectory, the policy parameters, the Generator state and the records."""
    a, b = ckpt.read_checkpoint(run), ckpt.read_checkpoint(reference)
    assert a.complete_trials == b.complete_trials
    for x, y in zip(a.trajectories, b.trajectories):
        for name in ("times", "states", "observed", "actions", "costs"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=f"{run}: {name}")
    np.testing.assert_array_equal(a.theta, b.theta)
    assert a.rng_state == b.rng_state
    keys = ("actual_cost", "predicted_cost", "experience_s", "solved", "search_iterations", "search_start")
    assert [[r[k] for k in keys] for r in a.records] == [[r[k] for k in keys] for r in b.records]


def _rows(out: Path) -> dict[str, dict]:
    data = json.loads((out / "sweep.json").read_text())
    assert data["format"] == "pilco-casadi.sweep/1"
    return {r["run"]: r for r in data["runs"]}


def _attempts(run: Path) -> list[dict]:
    return json.loads((run / "sweep_attempts.json").read_text())


def _complete_trials(run: Path) -> int:
    try:
        return json.loads((run / "checkpoint.json").read_text())["complete_trials"]
    except (OSError, ValueError, KeyError):
        return 0


def _dies(pid: int, limit_s: float = 30.0) -> bool:
    """Whether the process ``pid`` is gone (or a zombie waiting to be reaped) within ``limit_s``."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


def _wait_for(condition, proc: subprocess.Popen, what: str, limit_s: float = 180.0) -> None:
    deadline = time.monotonic() + limit_s
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended before {what}: {proc.stderr.read()[-2000:] if proc.stderr else ''}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {what} within {limit_s:.0f} s")
        time.sleep(0.01)


@pytest.mark.slow
def test_a_sweep_on_two_workers_equals_the_runs_made_one_by_one(scenario_file, alone, tmp_path):
    out = tmp_path / "sweep"
    proc = _cli("sweep", str(scenario_file), "--seeds", "0-3", "--workers", "2", "--out", str(out), *SWEEP_OPTIONS)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = _rows(out)
    names = [f"pendulum-short-search.max_iter=60-seed{s}" for s in SEEDS]
    assert list(rows) == names and all(r["status"] == "done" for r in rows.values())
    for seed, name in zip(SEEDS, names):
        assert_same_run(out / name, alone[seed])
        assert rows[name]["attempts"] == 1 and rows[name]["resumed_from"] == 0
        assert rows[name]["trials"] == 7 and rows[name]["experience_s"] == pytest.approx(14.0)
        assert 0.0 <= rows[name]["success_rate"] <= 1.0
    assert len({r["worker"] for r in rows.values()}) == 2  # both workers ran runs
    started = [rows[n]["started_at"] for n in names]
    assert max(started[:2]) < min(started[2:])  # in the sweep's order as workers became free
    # the table is printed and written as CSV, with the plot beside it
    assert "exp. to robust (s)" in proc.stdout and "4 run(s) to do on local (2 worker(s))" in proc.stdout
    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert csv_lines[0].startswith("run,scenario,setting,seed,status,solved") and len(csv_lines) == 5
    assert (out / "sweep.png").stat().st_size > 0
    # the progress display counted the runs as they went
    assert " running, 0 failed" in proc.stdout and "4/4 done, 0 running, 0 failed, 0 waiting" in proc.stdout
    assert all(r["blas_threads"] == 1 for r in rows.values())  # the local cluster's workers: OpenBLAS alone


@pytest.mark.slow
def test_several_starts_inside_a_sweep_run_while_other_runs_wait_for_its_worker(scenario_file, tmp_path):
    # one worker thread, three runs waiting for it, and trials of three searches: more searches than twice the
    # cluster's threads, which the scheduler would queue behind the waiting runs for ever
    out = tmp_path / "sweep"
    proc = _cli("sweep", str(scenario_file), "--seeds", "0-3", "--workers", "1", "--out", str(out),
                "--set", "search.max_iter=20", "--set", "trials=1", "--set", "starts.n=3", "--rollouts", "1",
                timeout=90)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = _rows(out)
    assert len(rows) == 4 and all(r["status"] == "done" for r in rows.values())
    for run in rows:
        assert "policy search, 3 starts in" in (out / run / "log.txt").read_text()


@pytest.mark.slow
def test_a_worker_killed_in_the_middle_of_a_run_resumes_it_from_its_checkpoint(scenario_file, alone, tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "pilco_casadi.cli", "sweep", str(scenario_file), "--seeds", "0-1",
                             "--workers", "2", "--out", str(out), *SWEEP_OPTIONS], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = out / "pendulum-short-search.max_iter=60-seed1"
    try:
        _wait_for(lambda: _complete_trials(victim) >= 2 and (victim / "sweep_attempts.json").is_file(), proc,
                  "a checkpoint of 2 trials of seed 1")
        killed_pid = _attempts(victim)[0]["pid"]
        os.kill(killed_pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr[-3000:]
    attempts = _attempts(victim)
    assert len(attempts) == 2 and attempts[0]["pid"] == killed_pid != attempts[1]["pid"]
    assert 2 <= attempts[1]["resumed_from"] < 7  # continued from the checkpoint, not from the start
    rows = _rows(out)
    assert rows[victim.name]["attempts"] == 2 and rows[victim.name]["resumed_from"] == attempts[1]["resumed_from"]
    log = (victim / "log.txt").read_text()
    assert f"resuming {victim} after {attempts[1]['resumed_from']} complete trial(s)" in log
    for seed in (0, 1):
        assert_same_run(out / f"pendulum-short-search.max_iter=60-seed{seed}", alone[seed])


@pytest.mark.slow
def test_a_sweep_killed_as_a_whole_continues_and_does_not_repeat_finished_runs(scenario_file, alone, tmp_path):
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "pilco_casadi.cli", "sweep", str(scenario_file), "--seeds", "0-3",
               "--workers", "2", "--out", str(out), *SWEEP_OPTIONS]
    runs = [out / f"pendulum-short-search.max_iter=60-seed{s}" for s in SEEDS]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own process group: the workers die with it

    def one_finished_one_half_done() -> bool:
        return (any((r / "sweep_result.json").is_file() for r in runs)
                and any(_complete_trials(r) >= 2 and not (r / "sweep_result.json").is_file() for r in runs))

    try:
        _wait_for(one_finished_one_half_done, proc, "a finished run beside one in progress")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stderr.close()
    finished = {r: (r / "sweep_result.json").read_text() for r in runs if (r / "sweep_result.json").is_file()}
    started = {r: len(_attempts(r)) for r in runs if (r / "sweep_attempts.json").is_file()}
    at_kill = {r: _complete_trials(r) for r in runs}
    for r in runs:  # every worker process died with the sweep
        for a in (_attempts(r) if r in started else []):
            assert _dies(a["pid"]), f"worker process {a['pid']} still runs"
    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{len(finished)} finished before" in again.stdout
    for r in runs:
        assert_same_run(r, alone[int(r.name[-1])])
        if r in finished:  # not run again: no new attempt, the result untouched
            assert (r / "sweep_result.json").read_text() == finished[r] and len(_attempts(r)) == started[r]
    interrupted = [r for r in runs if r not in finished and r in started]
    # each interrupted run continued from the trials it had when the sweep died (one may have just begun)
    assert any(at_kill[r] >= 2 for r in interrupted)
    assert all(_attempts(r)[-1]["resumed_from"] == at_kill[r] for r in interrupted)
    assert all(row["status"] == "done" for row in _rows(out).values())


@pytest.mark.slow
def test_a_sweep_runs_on_a_scheduler_with_two_workers_started_as_separate_processes(scenario_file, alone, tmp_path):
    address_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}  # the nannies set it for workers
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(address_file)], cwd=tmp_path, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(address_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([*dask, "worker", address, "--nthreads", "1", "--resources", "runs=1",
                                           "--no-dashboard", "--host", "127.0.0.1"], cwd=tmp_path, env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "sweep"
        proc = _cli("sweep", str(scenario_file), "--seeds", "0-1", "--scheduler", address, "--out", str(out),
                    *SWEEP_OPTIONS)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert f"2 run(s) to do on {address}" in proc.stdout
        rows = _rows(out)
        assert all(r["status"] == "done" and r["worker"].startswith("tcp://127.0.0.1:") for r in rows.values())
        for seed in (0, 1):
            assert_same_run(out / f"pendulum-short-search.max_iter=60-seed{seed}", alone[seed])
        # started without OPENBLAS_NUM_THREADS, the workers' nannies set it: no task had to limit OpenBLAS
        assert all(r["blas_threads"] == 1 for r in rows.values())
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
