"""Several policy searches per learned trial from different starts, in parallel; the best predicted J wins.

With ``LearnSettings.starts.n = n > 1`` the learner's policy search of a trial becomes ``n`` searches of the same
objective (eq. 5 on the trial's model, with the trial's exploration weight), each from its own start, and the
policy executed is the one of the search that ended at the lowest objective value (ties: the lowest start
index).

How the starts are drawn (so a run stays deterministic and resumable bit for bit)
    Start 0 is the start of the one search of ``n = 1``: the current policy, or after a stall the fresh initial
    policy drawn for the restart from the run's Generator, as with one start. Then the learner draws **one**
    integer ``s = rng.integers(2**63)`` from the run's Generator, and every other start comes from a Generator
    of its own, ``numpy.random.default_rng([s, k])`` for start ``k = 1 .. n-1``: odd ``k`` a fresh initial
    policy (the scenario's initialisation, as for the first trial), even ``k`` a perturbed copy of the current
    policy, ``theta_i + perturbation * max(|theta_i|, 1) * e_i`` with ``e`` standard normal. All starts are drawn
    before any search runs, so what a search finds, where it runs and in which order the searches end change
    nothing that is drawn; the run's Generator advances by exactly one draw per learned trial, and the
    checkpoint after the trial holds its state, so a resumed run draws the same starts. ``n = 1`` draws
    nothing more and is the learner as it was, bit for bit. A stall with ``StallSettings.mode = "compete"``
    adds the current policy as a last start (``"previous"``), drawing nothing for it; when it wins, the trial's
    ``search_start`` is ``"previous"``, not ``"stall"``.

Where the searches run
    Each search is one job (:class:`StartJob`: the start, the objective's structure and fixed inputs as
    arrays, the search and native-code settings) solved by :func:`solve_start`, which builds the value
    function in the process that runs it. Every job runs the same code on the same numbers wherever it runs:
    on the Dask cluster of ``LearnSettings.client`` (a ``distributed.Client`` or a scheduler address), on the
    cluster of the Dask worker the run itself runs on (the run's task secedes from the worker's thread pool
    while it waits, so the worker can take jobs, and keeps its ``runs`` resource, so no other run lands
    there), or else in a pool of local processes (spawned, OpenBLAS single-threaded, one per core at most,
    kept for the next trials and closed at exit).

A start whose objective is not finite at its start point gives no search; when no start does, the current
policy is kept (``search_start = "kept"``), without the extra fresh start that ``n = 1`` tries.
"""

from __future__ import annotations

import atexit
import concurrent.futures
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pilco_casadi.errors import InvalidArgumentError, NonFiniteObjectiveError
from pilco_casadi.learning.objective import ValueProblem
from pilco_casadi.learning.search import PolicySearchSettings, minimise
from pilco_casadi.learning.settings import StartSettings
from pilco_casadi.moments import compiled as _compiled
from pilco_casadi.moments import horizon as _horizon
from pilco_casadi.moments.compiled import CompileSettings

__all__ = ["Start", "StartJob", "StartOutcome", "MultiStartResult", "draw_starts", "solve_start", "best_start",
           "search_from_starts", "compete_gap"]

START_KINDS = ("previous", "stall", "fresh", "perturbed")
"""What a start is: the current policy, the fresh initial policy of a stall restart, a fresh initial policy, a
perturbed copy of the current policy."""


@dataclass
class Start:
    """One start of a multi-start search: ``kind`` (one of :data:`START_KINDS`) and ``theta`` (n_theta,)."""

    kind: str
    theta: np.ndarray


@dataclass
class StartJob:
    """Everything one search needs, as plain values (picklable, for another process or machine).

    Attributes
    ----------
    index : the start's index; theta0 : (n_theta,) its parameters
    structure : the horizon structure of the objective; fixed : its fixed inputs as arrays (name -> array)
    b : the exploration weight; search : the optimiser's settings; compile : the native-code settings
    """

    index: int
    theta0: np.ndarray
    structure: _horizon.Structure
    fixed: dict[str, np.ndarray]
    b: float
    search: PolicySearchSettings
    compile: CompileSettings


@dataclass
class StartOutcome:
    """The end of one search: ``value`` None when the objective was not finite at the start (``message``
    says why). ``theta`` (n_theta,) the best point, ``initial_value``, ``n_iter``, ``n_eval``, ``wall_s``,
    ``message`` as in :class:`~pilco_casadi.learning.search.SearchResult`; ``host`` and ``pid`` of the process
    that ran it."""

    index: int
    theta: np.ndarray | None
    value: float | None
    initial_value: float | None
    n_iter: int
    n_eval: int
    wall_s: float
    message: str
    host: str = ""
    pid: int = 0


@dataclass
class MultiStartResult:
    """The outcome of a multi-start search: the fields of the trial's record and every start's outcome.

    Attributes
    ----------
    theta : (n_theta,) the winner's parameters (the current policy when no start could search)
    kind : the trial's ``search_start`` (see :data:`pilco_casadi.learning.learner.SEARCH_STARTS`)
    winner : index of the winning start, None when none could search
    wall_s : wall time of all the searches, from the first job sent to the last result back
    iterations : the winner's iterations; message : one line naming the winner and every start's value
    outcomes : one :class:`StartOutcome` per start, in start order
    """

    theta: np.ndarray
    kind: str
    winner: int | None
    wall_s: float
    iterations: int
    message: str
    outcomes: list[StartOutcome]


def draw_starts(theta: np.ndarray, first: Start, settings: StartSettings, rng: np.random.Generator,
                fresh: Callable[[np.random.Generator], np.ndarray]) -> list[Start]:
    """The ``settings.n`` starts of a learned trial (the scheme of the module docstring).

    Parameters
    ----------
    theta : (n_theta,) the current policy
    first : start 0 (the current policy, or the fresh policy of a stall restart)
    settings : the number of starts and the size of the perturbations
    rng : the run's Generator; one integer is drawn from it when ``settings.n > 1``, nothing otherwise
    fresh : draws a fresh initial policy (n_theta,) from the Generator it is given

    Returns
    -------
    list of Start, ``settings.n`` of them, start 0 first
    """
    theta = np.asarray(theta, dtype=float).ravel()
    starts = [first]
    if settings.n == 1:
        return starts
    seed = int(rng.integers(2**63))
    for k in range(1, settings.n):
        sub = np.random.default_rng([seed, k])
        if k % 2 == 1:
            starts.append(Start("fresh", np.asarray(fresh(sub), dtype=float).ravel()))
        else:
            step = settings.perturbation * np.maximum(np.abs(theta), 1.0) * sub.standard_normal(theta.size)
            starts.append(Start("perturbed", theta + step))
    return starts


def solve_start(job: StartJob) -> StartOutcome:
    """Run one search of a :class:`StartJob` in this process (the value function is built, or taken from this
    process's cache, for the job's structure).

    Returns
    -------
    StartOutcome
        With ``value`` None when the objective or its gradient is not finite at ``job.theta0``.
    """
    problem = ValueProblem(job.structure, {k: ca.DM(v) for k, v in job.fixed.items()},
                           _compiled.fast_value_function(job.structure, job.compile))
    host, pid = os.uname().nodename, os.getpid()

    def fun(th: np.ndarray) -> tuple[float, np.ndarray]:
        return problem.objective(th, job.b)

    try:
        res = minimise(fun, job.theta0, job.search)
    except NonFiniteObjectiveError as exc:
        return StartOutcome(job.index, None, None, None, 0, 1, 0.0, str(exc), host, pid)
    return StartOutcome(job.index, res.theta, res.value, res.initial_value, res.n_iter, res.n_eval, res.wall_s,
                        res.message, host, pid)


def best_start(outcomes: Sequence[StartOutcome], handicap: Sequence[float] | None = None) -> int | None:
    """Index (into ``outcomes``) of the search that ended lowest, the lowest start index among equal values;
    None when no start could search. ``handicap`` (one number per outcome, default all 0) is added to each
    value for the comparison: a start with handicap h wins only when it ends more than h below the others."""
    extra = [0.0] * len(outcomes) if handicap is None else [float(h) for h in handicap]
    found = [(o.value + h, o.index, i) for i, (o, h) in enumerate(zip(outcomes, extra)) if o.value is not None]
    return min(found)[2] if found else None


_CURRENT_KINDS = ("previous", "perturbed")
"""The starts at or near the current policy: in a competing stall restart they must beat the fresh ones."""


def _winner(starts: Sequence[Start], outcomes: Sequence[StartOutcome],
           keep_current: float | None = None) -> tuple[int | None, str]:
    """The winning start of a multi-start search and the trial's ``search_start``.

    Parameters
    ----------
    starts, outcomes : the starts and their outcomes, in start order
    keep_current : None for the plain rule: the lowest objective wins, and after a stall (start 0 of kind
        ``"stall"``) the trial's kind is ``"stall"`` whichever start won. A number for a competing stall
        restart: a start at or near the current policy (:data:`_CURRENT_KINDS`) wins only when it ends more than
        ``keep_current`` below every fresh start, and when it wins the trial's kind is its own (the stall was
        not left)

    Returns
    -------
    (index of the winner or None when no start could search, the trial's kind)
    """
    handicap = None if keep_current is None else [
        float(keep_current) if st.kind in _CURRENT_KINDS else 0.0 for st in starts]
    win = best_start(outcomes, handicap)
    if win is None:
        return None, "kept"
    kind = starts[win].kind
    if starts[0].kind == "stall" and (keep_current is None or kind not in _CURRENT_KINDS):
        kind = "stall"  # the trial's search was a restart on a stall
    return win, kind


def compete_gap(starts: Sequence[Start], result: MultiStartResult) -> float | None:
    """How far below the best fresh start's objective the winner of a competing search ended, as a share of the
    fresh one's: ``(J_fresh - J_winner) / |J_fresh|``, when a start at or near the current policy
    (:data:`_CURRENT_KINDS`) won; None when a fresh start won, or no fresh start or no winner has a finite
    value."""
    if result.winner is None or starts[result.winner].kind not in _CURRENT_KINDS:
        return None
    won = result.outcomes[result.winner].value
    fresh = [o.value for st, o in zip(starts, result.outcomes) if st.kind not in _CURRENT_KINDS and o.value is not None]
    if won is None or not fresh or min(fresh) == 0.0:
        return None
    return float((min(fresh) - won) / abs(min(fresh)))


def search_from_starts(problem: ValueProblem, b: float, starts: Sequence[Start], search: PolicySearchSettings,
                       compile_settings: CompileSettings, client: Any, current: np.ndarray,
                       keep_current: float | None = None) -> MultiStartResult:
    """Search from every start in parallel and keep the best (see the module docstring for where they run).

    Parameters
    ----------
    problem : the objective of the trial; b : its exploration weight
    starts : the starts (:func:`draw_starts`); search : the optimiser's settings for each search
    compile_settings : native-code settings for the value functions built by the jobs
    client : ``LearnSettings.client`` (None, a ``distributed.Client`` or a scheduler address)
    current : (n_theta,) the current policy, kept when no start could search
    keep_current : for a competing stall restart (``StallSettings.tolerance``; see :func:`_winner`), else None

    Returns
    -------
    MultiStartResult
    """
    fixed = {k: np.asarray(v) for k, v in problem.fixed.items()}
    jobs = [StartJob(k, np.asarray(s.theta, dtype=float), problem.structure, fixed, float(b), search,
                     compile_settings) for k, s in enumerate(starts)]
    t0 = time.perf_counter()
    outcomes = sorted(_run_jobs(jobs, client), key=lambda o: o.index)
    wall = time.perf_counter() - t0
    win, kind = _winner(starts, outcomes, keep_current)
    values = ", ".join(f"{k} {s.kind} " + ("not finite" if o.value is None else f"{o.value:.4f}")
                       for k, (s, o) in enumerate(zip(starts, outcomes)))
    if win is None:
        return MultiStartResult(np.asarray(current, dtype=float), "kept", None, wall, 0,
                                f"skipped, the current policy is kept: the objective was not finite at any of the "
                                f"{len(starts)} starts ({outcomes[0].message})", outcomes)
    o = outcomes[win]
    assert o.theta is not None and o.value is not None and o.initial_value is not None
    message = (f"start {win} of {len(starts)} ({starts[win].kind}) won: J {o.initial_value:.3f} -> {o.value:.3f} "
               f"in {o.n_iter} iterations: {o.message}; starts ended at {values}")
    return MultiStartResult(o.theta, kind, win, wall, o.n_iter, message, outcomes)


# -- executors ---------------------------------------------------------------------------------------------

def _run_jobs(jobs: list[StartJob], client: Any) -> list[StartOutcome]:
    """Solve the jobs on the client's cluster, the cluster of the current Dask worker, or local processes."""
    if client is None:
        worker_client = _worker_client()
        if worker_client is not None:
            return _run_on_dask(worker_client, jobs, in_worker=True)
        return _run_local(jobs)
    if isinstance(client, str):
        client = _connect(client)
    return _run_on_dask(client, jobs, in_worker=_worker_client() is not None)


def _worker_client() -> Any:
    """A client of the cluster when this code runs inside a Dask worker's task, else None."""
    try:
        from distributed import get_client, get_worker
    except ImportError:  # pragma: no cover - dask[distributed] is a dependency
        return None
    try:
        get_worker()
    except ValueError:  # not inside a worker's task
        return None
    return get_client()


_CLIENTS: dict[str, Any] = {}


def _connect(address: str) -> Any:
    """A client of the scheduler at ``address``, one per address and process (kept for the next trials)."""
    if address not in _CLIENTS:
        from distributed import Client

        try:
            _CLIENTS[address] = Client(address, timeout=30, set_as_default=False)
        except OSError as exc:
            raise InvalidArgumentError(f"client: cannot reach the Dask scheduler at {address!r}: {exc}") from exc
    return _CLIENTS[address]


def _run_on_dask(client: Any, jobs: list[StartJob], in_worker: bool) -> list[StartOutcome]:
    # The searches may go to any worker, but they name the workers there are: a task with worker restrictions is
    # never "root-ish" to the scheduler, so it is never held in the scheduler's queue. Unrestricted, more searches
    # than twice the cluster's threads would be queued until a worker has a free slot, and inside a sweep the runs
    # waiting for a worker count as that worker's tasks: the searches of the running run would wait for ever.
    workers = list(client.scheduler_info(n_workers=-1)["workers"])
    where = dict(workers=workers, allow_other_workers=True) if workers else {}
    futures = [client.submit(solve_start, job, pure=False, key=f"pilco-start-{os.getpid()}-{time.time_ns()}-{k}",
                             **where) for k, job in enumerate(jobs)]
    if not in_worker:
        return list(client.gather(futures))
    from distributed import rejoin, secede

    secede()  # the worker's thread is free for the jobs while this task waits (it keeps its resources)
    try:
        return list(client.gather(futures))
    finally:
        rejoin()


_POOL: dict[str, Any] = {}


def _init_local_process() -> None:
    """One BLAS thread in a local search process (threadpoolctl, process-wide, once NumPy is loaded)."""
    import numpy  # noqa: F401  (loads OpenBLAS, so the limit reaches it)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")


def _run_local(jobs: list[StartJob]) -> list[StartOutcome]:
    size = max(1, min(len(jobs), os.cpu_count() or 1))
    pool = _POOL.get("pool")
    if pool is None or _POOL.get("size", 0) < size:
        if pool is not None:
            pool.shutdown()
        pool = concurrent.futures.ProcessPoolExecutor(size, mp_context=multiprocessing.get_context("spawn"),
                                                      initializer=_init_local_process)
        _POOL.update(pool=pool, size=size)
    return list(pool.map(solve_start, jobs))


@atexit.register
def _close_pool() -> None:
    pool = _POOL.pop("pool", None)
    if pool is not None:
        pool.shutdown(cancel_futures=True)
