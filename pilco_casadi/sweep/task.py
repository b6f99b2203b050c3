"""One run of a sweep as a task: learn (or continue) the run in its folder, judge its policies, record the result.

:func:`run_task` runs in a Dask worker process (or in the caller's process, for runs made one after another). It
is safe to run again at any point: the learner resumes from the run's last checkpoint (``Learner(...,
resume=True)``), so a task restarted after its worker died continues the run, and a task of a run that already
finished returns the recorded result without running anything. Files it adds to the run folder, beside those of
the learner (each written atomically):

``sweep_attempts.json``
    One entry per start of a task on the run: worker address, host, process id, time, and the number of
    complete trials the run had then (``resumed_from``; 0 for a fresh run).
``sweep_result.json``
    The run's result row (:data:`ROW_KEYS`), written last: a run is finished for the sweep when this file
    exists and names the run's scenario and settings.
``log.txt``
    The learner's progress lines, each attempt's appended.

The success rate of a policy is :func:`pilco_casadi.learning.evaluation.success_rate` over ``rollouts`` fresh
rollouts from the start distribution (not experience), with ``numpy.random.default_rng(10_000 + seed)`` for
every policy of a run (the same start states for each). The learned trials' policies of the scenario's whole
horizon (not those of the shorter trials of a horizon curriculum, which the learner does not judge either) are
judged in order until one is robust (success rate >= :data:`~pilco_casadi.learning.settings.ROBUST_RATE`), and
the final policy always: ``experience_to_robust_s`` is the experience up to the first learned trial whose policy
is robust. A rate the learner recorded itself (a ``success_rate`` in a trial's record) is taken as it is.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from pilco_casadi._util.files import atomic_write_text
from pilco_casadi.errors import PilcoError
from pilco_casadi.learning import checkpoint as _checkpoint
from pilco_casadi.learning.evaluation import evaluation_generator, success_rate
from pilco_casadi.learning.learner import Learner, TrialRecord
from pilco_casadi.learning.objective import horizon_structure
from pilco_casadi.learning.runs import load_policy
from pilco_casadi.learning.scenarios import Scenario
from pilco_casadi.learning.settings import LearnSettings
from pilco_casadi.moments.horizon import controller_function
from pilco_casadi.sweep.spec import ROBUST_RATE

__all__ = ["RunJob", "run_task", "read_result", "ROW_KEYS", "RESULT_FILE", "ATTEMPTS_FILE", "EVENT_TOPIC"]

RESULT_FILE = "sweep_result.json"
ATTEMPTS_FILE = "sweep_attempts.json"
EVENT_TOPIC = "pilco-casadi-sweep"
"""The Dask event topic of the tasks' progress (start, each trial, end)."""

ROW_KEYS = ("run", "scenario", "setting", "seed", "status", "solved", "experience_to_solve_s", "robust",
            "experience_to_robust_s", "success_rate", "trials", "experience_s", "wall_s", "task_wall_s",
            "evaluation_wall_s", "worker", "host", "pid", "attempts", "resumed_from", "stop_reason", "error")
"""The columns of a result row (``sweep.json``, the CSV table); ``success_rates`` (trial index -> rate of the
policies judged), ``blas_threads`` (the BLAS threads the task found in its process, limited to one for the run
when more), ``started_at`` and ``ended_at`` (Unix times of the task's start and end; with ``received_at``, when
the sweep had the result, they give the scheduler's overhead) are in ``sweep.json`` only."""


@dataclass
class RunJob:
    """A run as a task: everything :func:`run_task` needs (picklable).

    Attributes
    ----------
    name, setting, seed : the run's name, setting name and seed; run_dir : its folder
    scenario, settings : the run's scenario and settings
    rollouts : fresh rollouts per judged policy (0: none judged)
    """

    name: str
    setting: str
    seed: int
    run_dir: str
    scenario: Scenario
    settings: LearnSettings
    rollouts: int = 20


def _identity(job: RunJob) -> dict[str, Any]:
    return {"scenario": job.scenario.to_dict(), "settings": job.settings.to_dict(), "rollouts": job.rollouts}


def _with_current_defaults(identity: Any) -> Any:
    """A recorded identity with its scenario and settings completed by the defaults of fields added since it was
    written (a field's default keeps the behaviour from before it existed, so the run is the same run); as it
    is when it cannot be read so."""
    try:
        scenario, settings = _checkpoint.current_layout(identity["scenario"], identity["settings"])
        return {**identity, "scenario": scenario, "settings": settings}
    except (PilcoError, KeyError, TypeError, ValueError):
        return identity


def read_result(job: RunJob) -> dict[str, Any] | None:
    """The recorded result row of a finished run, None when the run is not finished (or the file belongs to
    another scenario, other settings or another number of rollouts)."""
    path = Path(job.run_dir) / RESULT_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or _with_current_defaults(data.get("identity")) != json.loads(json.dumps(
            _identity(job))):
        return None
    row = data.get("row")
    return row if isinstance(row, dict) else None


def _where() -> tuple[str, Any]:
    """(worker address or "local", the Dask worker or None)."""
    try:
        from distributed import get_worker

        worker = get_worker()
        return str(worker.address), worker
    except (ImportError, ValueError):
        return "local", None


class _TaskLog:
    """The learner's log stream in a task: every line to ``log.txt``; trial lines also as Dask events."""

    def __init__(self, path: Path, run: str, worker: Any) -> None:
        self.file: TextIO = path.open("a", encoding="utf-8")
        self.run, self.worker = run, worker

    def write(self, text: str) -> int:
        self.file.write(text)
        for line in text.splitlines():
            if line.lstrip().startswith("trial ") and self.worker is not None:
                self.worker.log_event(EVENT_TOPIC, {"run": self.run, "kind": "trial", "line": line.strip()})
        return len(text)

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def _blas_limit() -> tuple[int, Any]:
    """(the most threads a BLAS library of the process has, a process-wide limit of them to one thread when that
    is more than one, as in a worker started without the environment a sweep sets, else None)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    found = max([int(i.get("num_threads", 1)) for i in threadpool_info() if i.get("user_api") == "blas"] or [1])
    return found, (threadpool_limits(1, user_api="blas") if found > 1 else None)


def run_task(job: RunJob) -> dict[str, Any]:
    """Learn or continue the run of ``job`` in its folder, judge its policies and record its result row.

    Returns
    -------
    dict
        The result row (:data:`ROW_KEYS` and ``success_rates``), also written to ``sweep_result.json``.

    Raises
    ------
    Whatever the learner raises (an invalid checkpoint in the folder, a failed GP training, a plant that cannot
    be opened); the run's checkpoint keeps every trial completed before.
    """
    done = read_result(job)
    if done is not None:
        return done
    t0, started_at = time.perf_counter(), time.time()
    address, worker = _where()
    out = Path(job.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    blas, limit = _blas_limit()
    try:
        start = _record_attempt(job, out, address)
        if worker is not None:
            worker.log_event(EVENT_TOPIC, {"run": job.name, "kind": "start", "worker": address,
                                           "pid": os.getpid(), "resumed_from": start["resumed_from"]})
        log = _TaskLog(out / "log.txt", job.name, worker)
        try:
            records, policy = _learn(job, out, log)
        finally:
            log.close()
        t_eval = time.perf_counter()
        rates = _judge(job, out, records, policy)
        row = _row(job, records, rates, out, address, start, time.perf_counter() - t_eval, t0)
        row.update(blas_threads=blas, started_at=started_at, ended_at=time.time())
    finally:
        if limit is not None:
            limit.restore_original_limits()
    atomic_write_text(out / RESULT_FILE, json.dumps({"identity": _identity(job), "row": row}, indent=2))
    if worker is not None:
        worker.log_event(EVENT_TOPIC, {"run": job.name, "kind": "done"})
    return row


def _record_attempt(job: RunJob, out: Path, address: str) -> dict[str, Any]:
    path = out / ATTEMPTS_FILE
    try:
        attempts = json.loads(path.read_text())
    except (OSError, ValueError):
        attempts = []
    resumed_from = 0
    if _checkpoint.has_checkpoint(out):
        try:
            resumed_from = _checkpoint.read_checkpoint(out).complete_trials
        except (OSError, ValueError):
            resumed_from = 0  # the learner says what is wrong with it
    entry = {"worker": address, "host": socket.gethostname(), "pid": os.getpid(), "time": time.time(),
             "resumed_from": resumed_from}
    attempts.append(entry)
    atomic_write_text(path, json.dumps(attempts, indent=2))
    return {**entry, "attempts": len(attempts)}


def _learn(job: RunJob, out: Path, log: Any) -> tuple[list[TrialRecord], Any]:
    """The run's records and final policy: continued from its checkpoint, or only read back when it had
    finished already (its files are then left as they are)."""
    learner = Learner(job.scenario, job.settings, out, log=log, resume=True)
    if learner.done and (out / "policy.casadi").is_file():
        learner.close()
        return learner.records, load_policy(out / "policy.casadi")
    result = learner.run()
    return result.trials, result.policy


def _judge(job: RunJob, out: Path, records: list[TrialRecord], final_policy: Any) -> dict[int, float]:
    """Success rates of the learned trials' policies of the whole horizon, in order until one is robust, and of
    the final one."""
    learned = [r for r in records if r.kind == "learned"]
    if job.rollouts == 0 or not learned:
        return {}
    rates: dict[int, float] = {}
    structure = horizon_structure(job.scenario, 1)

    def judge(rec: TrialRecord, policy: Any) -> float:
        recorded = getattr(rec, "success_rate", None)
        if recorded is not None:  # the learner judged it itself
            return float(recorded)
        return success_rate(job.scenario, policy, evaluation_generator(job.seed), job.rollouts).rate

    for rec in learned[:-1]:
        path = out / f"prediction_{rec.index:02d}.npz"
        if not path.is_file() or not rec.whole_horizon(job.scenario.steps):
            continue
        with np.load(path, allow_pickle=False) as saved:
            theta = np.array(saved["theta"])
        rates[rec.index] = judge(rec, controller_function(structure, theta, job.scenario.u_max))
        if rates[rec.index] >= ROBUST_RATE:
            break
    rates[learned[-1].index] = judge(learned[-1], final_policy)
    return rates


def _row(job: RunJob, records: list[TrialRecord], rates: dict[int, float], out: Path, address: str,
         start: dict[str, Any], eval_wall: float, t0: float) -> dict[str, Any]:
    summary = json.loads((out / "summary.json").read_text())
    solved = next((r for r in records if r.solved), None)
    robust = next((r for r in records if rates.get(r.index, 0.0) >= ROBUST_RATE), None)
    final = max(rates) if rates else None
    return {
        "run": job.name, "scenario": job.scenario.name, "setting": job.setting, "seed": job.seed, "status": "done",
        "solved": solved is not None, "experience_to_solve_s": None if solved is None else solved.experience_s,
        "robust": None if final is None else rates[final] >= ROBUST_RATE,
        "experience_to_robust_s": None if robust is None else robust.experience_s,
        "success_rate": None if final is None else rates[final],
        "trials": len(records), "experience_s": records[-1].experience_s if records else 0.0,
        "wall_s": float(summary["wall_s"]), "task_wall_s": time.perf_counter() - t0, "evaluation_wall_s": eval_wall,
        "worker": address, "host": start["host"], "pid": start["pid"], "attempts": start["attempts"],
        "resumed_from": start["resumed_from"], "stop_reason": summary.get("stop_reason"), "error": None,
        "success_rates": {str(k): v for k, v in rates.items()},
    }
