"""Why robust policies fail on held-out start states: where the failed rollouts start, and how they fail.

For the entries of ``results/learning.json`` given (``benchmarks/learning.py``), takes every run whose final policy
is robust, runs that policy again over the entry's 20 held-out rollouts (the same start states and noise as its
``held_out_success_20``, which is checked), and sorts each rollout by the largest immediate cost over the solved
criterion's window (the last ``solved_window_s``): solved (below ``solved_cost`` throughout), a near miss (above it,
but below 0.5: the pendulum is held, a little outside the band the criterion allows) or lost (0.5 or more: the
swing-up failed or the pendulum fell). It reports how far out the starts of each kind lie, as the Mahalanobis
distance sqrt((x0 - mu0)' S0^-1 (x0 - mu0)) under the start distribution (in 4 dimensions its median is about 1.83),
and the share of lost rollouts among the starts beyond and within a few distances.

It also reports the selection bias of the robust stop: the held-out success of the final policies by the success
over their own evaluation rollouts at the stop (18, 19 or 20 of 20).

Writes ``benchmarks/results/held_out_failures.json`` (one entry per ``--key``).

Usage::

    python3 benchmarks/held_out_failures.py cartpole-hardware-learn-starts2 cartpole-hardware-learn-seeds30-starts2 \
        --key cartpole-hardware

A few seconds per run (20 rollouts of the FMU); not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the pilco-casadi command, before NumPy loads

import numpy as np
from _results import merge_entry  # benchmarks/_results.py, beside this script
from learning import held_out_evaluation  # benchmarks/learning.py: the held-out rollouts of its entries

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.runs import load_policy, read_run
from pilco_casadi.learning.scenarios import Scenario, get_scenario

RESULTS = Path(__file__).resolve().parent / "results"
LOST_COST = 0.5
DISTANCES = (1.5, 2.0, 2.5, 3.0)


def _quartiles(values: list[float]) -> list[float] | None:
    return None if not values else [float(v) for v in np.percentile(values, [25, 50, 75])]


def _scenario_of(run: dict) -> Scenario:
    """The scenario the run learned, as its checkpoint saved it; for a checkpoint of code that never landed, the
    built-in scenario of its folder's name (the held-out check of :func:`main` guards it)."""
    try:
        return read_run(run["run_dir"])[1]
    except InvalidArgumentError as exc:
        name = Path(run["run_dir"]).name.split("-learn")[0]
        print(f"{run['run_dir']}: {exc}; judged with the built-in {name} (the held-out check guards it)")
        return get_scenario(name)


def _sort_rollouts(scenario: Scenario, trajectories: list, kinds: dict[str, list[float]],
                   near_peaks: list[float]) -> None:
    """Add each rollout's start distance to its kind (solved, near miss, lost) and each near miss's peak cost."""
    S0_inv = np.linalg.inv(scenario.S0)
    for tr in trajectories:
        window = tr.times >= tr.times[-1] - scenario.solved_window_s - 1e-9
        peak = float(np.max(tr.costs[window]))
        dx = tr.states[0] - scenario.mu0
        kind = "solved" if peak < scenario.solved_cost else "near_miss" if peak < LOST_COST else "lost"
        kinds[kind].append(float(np.sqrt(dx @ S0_inv @ dx)))
        if kind == "near_miss":
            near_peaks.append(peak)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("entries", nargs="+", help="keys of results/learning.json (one scenario)")
    ap.add_argument("--key", required=True, help="the key of this report in results/held_out_failures.json")
    args = ap.parse_args()
    data = json.loads((RESULTS / "learning.json").read_text())
    names = set()
    kinds: dict[str, list[float]] = {"solved": [], "near_miss": [], "lost": []}
    near_peaks: list[float] = []
    by_stop: dict[str, list[float]] = {}
    for key in args.entries:
        for run in data[key]["runs"]:
            if not run.get("final_robust", run.get("experience_to_robust_s") is not None):
                continue
            scenario = _scenario_of(run)
            names.add(scenario.name)
            ev = held_out_evaluation(scenario, run["seed"], load_policy(Path(run["run_dir"]) / "policy.casadi"))
            if ev.rate != run["held_out_success_20"]:
                raise SystemExit(f"{key} seed {run['seed']}: held-out success {ev.rate}, the entry says "
                                 f"{run['held_out_success_20']}; the run folder or the code changed")
            by_stop.setdefault(f"{run['success_rate_20']:g}", []).append(ev.rate)
            _sort_rollouts(scenario, ev.trajectories, kinds, near_peaks)
    if len(names) != 1:
        raise SystemExit(f"the entries are of several scenarios: {sorted(names)}")
    everything = [d for v in kinds.values() for d in v]
    lost = np.array(kinds["lost"])
    report = {
        "entries": args.entries, "scenario": names.pop(), "robust_runs": sum(len(v) for v in by_stop.values()),
        "rollouts": {k: len(v) for k, v in kinds.items()},
        "start_distance_quartiles": {k: _quartiles(v) for k, v in kinds.items()},
        "near_miss_peak_cost_quartiles": _quartiles(near_peaks),
        "lost_share_beyond": {f"{d:g}": float(np.sum(lost > d) / max(1, sum(x > d for x in everything)))
                              for d in DISTANCES},
        "lost_share_within": {f"{d:g}": float(np.sum(lost <= d) / max(1, sum(x <= d for x in everything)))
                              for d in DISTANCES},
        "held_out_by_stop_success": {k: {"runs": len(v), "at_least_0.95": sum(h >= 0.95 for h in v),
                                         "mean": float(np.mean(v))} for k, v in sorted(by_stop.items())},
    }
    merge_entry(RESULTS / "held_out_failures.json", args.key, report)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
