"""Which evaluation path of the policy-search objective pays, measured per search within one learning run.

One run of the README's main command (``cartpole``, ``--stop-when-solved``, the seed given) on the learner's
default settings but with ``value_function = "kernels"`` (the path it used before; both paths give the same
numbers bit for bit, so the run is the same). Before each policy search, for the search's structure (the GP data
padded to its size bucket):

- the value function compiled as a whole (``compiled_value_function``: CasADi's C code of the kernel graph
  linked with the native kernels) is built into an empty cache folder the first time the structure occurs;
  its compile time is the CPU time of the compiler processes and of this process (code generation);
- one evaluation of J and dJ at the search's start is timed on both paths, interleaved, CPU time of this process
  (median of 5): ``kernels`` (native kernels, the rest on CasADi's virtual machine) and ``compiled``;
- the search's own evaluations are counted.

Per search: the evaluation time the compiled path saves (evaluations x difference), against the compile time
of its structure (counted once per size bucket; a later search of the same bucket, or a later run, loads the
library from the disk cache in milliseconds). Written to ``benchmarks/results/evaluation_path.json`` with the
machine's load average (a shared two-core machine: CPU times rise with the load, so the figures of one run
are compared with each other).

Usage::

    python3 benchmarks/evaluation_path.py [--seed 0] [--output benchmarks/results/evaluation_path.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _cpu() -> float:
    """CPU time of this process and of its finished children (the compiler), in seconds."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _median_cpu(f, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        f()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def measure(seed: int) -> dict:
    import pilco_casadi.learning.learner as learner_module
    from pilco_casadi.learning.scenarios import get_scenario
    from pilco_casadi.learning.settings import LearnSettings
    from pilco_casadi.moments import compiled as _compiled
    from pilco_casadi.moments.compiled import CompileSettings

    cold = CompileSettings(cache_dir=Path(tempfile.mkdtemp(prefix="pilco_evaluation_path_")))
    settings = LearnSettings(seed=seed, stop_when_solved=True, compile=CompileSettings(value_function="kernels"))
    real_problem = learner_module.value_problem
    structures: dict = {}
    searches: list[dict] = []

    def value_problem(scenario, gp, compile_settings=None, *args, **kw):  # the learner's (steps, spread) pass through
        problem = real_problem(scenario, gp, compile_settings, *args, **kw)
        st = problem.structure
        entry = {"n_data": int(gp.moment_inputs()["X"].shape[0]), "bucket": st.n, "evaluations": 0}
        if st not in structures:
            c0, w0 = _cpu(), time.perf_counter()
            whole = _compiled.compiled_value_function(st, cold)
            structures[st] = dict(function=whole, compile_cpu_s=_cpu() - c0, compile_wall_s=time.perf_counter() - w0)
            entry["compile_cpu_s"] = round(structures[st]["compile_cpu_s"], 2)
            entry["compile_wall_s"] = round(structures[st]["compile_wall_s"], 2)
        else:
            entry["compile_cpu_s"] = 0.0  # the bucket's library is in the cache already
        whole = structures[st]["function"]
        fast = problem.evaluator.fast
        theta = learner_run.theta
        args = dict(theta=theta, b=0.0, **problem.fixed)
        a, b = fast(**args), whole(**args)
        entry["bit_identical"] = bool(float(a["J"]) == float(b["J"]) and np.array_equal(np.asarray(a["dJ"]),
                                                                                        np.asarray(b["dJ"])))
        kernels_s, compiled_s = [], []
        for _ in range(5):
            kernels_s.append(_median_cpu(lambda: fast(**args), 1))
            compiled_s.append(_median_cpu(lambda: whole(**args), 1))
        entry["kernels_ms"] = round(1e3 * statistics.median(kernels_s), 2)
        entry["compiled_ms"] = round(1e3 * statistics.median(compiled_s), 2)
        real_objective = problem.objective

        def counted(th, bb):
            entry["evaluations"] += 1
            return real_objective(th, bb)

        problem.objective = counted  # type: ignore[method-assign]
        searches.append(entry)
        return problem

    learner_module.value_problem = value_problem
    try:
        learner_run = learner_module.Learner(get_scenario("cartpole"), settings, log=None)
        t0 = time.perf_counter()
        result = learner_run.run()
        wall = time.perf_counter() - t0
    finally:
        learner_module.value_problem = real_problem
    for entry in searches:
        entry["saved_cpu_s"] = round(entry["evaluations"] * (entry["kernels_ms"] - entry["compiled_ms"]) / 1e3, 2)
        entry["pays_with_a_cold_cache"] = entry["saved_cpu_s"] > entry["compile_cpu_s"]
    return {
        "scenario": "cartpole", "seed": seed, "solved": bool(result.solved),
        "experience_to_solve_s": result.experience_to_solve_s, "run_wall_s": round(wall, 1),
        "searches": searches,
        "total_saved_cpu_s": round(sum(e["saved_cpu_s"] for e in searches), 1),
        "total_compile_cpu_s": round(sum(e["compile_cpu_s"] for e in searches), 1),
        "total_search_evaluation_cpu_s_kernels": round(sum(e["evaluations"] * e["kernels_ms"] for e in searches) / 1e3,
                                                       1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", default=str(ROOT / "benchmarks" / "results" / "evaluation_path.json"))
    args = p.parse_args()
    from _results import merge_entry  # benchmarks/_results.py, beside this script

    load0 = os.getloadavg()[0]
    entry = measure(args.seed)
    entry["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "load_avg_1min_before": round(load0, 2), "load_avg_1min_after": round(os.getloadavg()[0], 2)}
    for s in entry["searches"]:
        print(s, flush=True)
    print({k: v for k, v in entry.items() if k != "searches"}, flush=True)
    merge_entry(Path(args.output), f"cartpole_seed{args.seed}", entry)


if __name__ == "__main__":
    main()
