"""Which finished runs would ``Scenario.solved_spread_keep`` change? A replay on their folders, without making them
again.

With ``solved_spread_keep = q`` a learned trial that searches from the wider start of ``solved_start_spread``
executes that search only when its policy's predicted cost from the scenario's start rose by at most ``q`` times
the horizon's steps over the policy it started from; else the trial searches again from the scenario's start. Up to
the first trial where that happens the run with the setting is the run without it, so the folders of runs made
without it say which runs it would change, and where (:func:`pilco_casadi.learning.widening_costs` rebuilds each
trial's model and judges the two policies on it, as the learner does).

Usage::

    python3 benchmarks/spread_keep.py --keep 0.1 --key cartpole-hardware-seeds80-119 \\
        runs/benchmark/cartpole-hardware-learn-seeds100-stop1-seed*

For every run folder, each trial searched from the wider start: the two costs, the rise as a share of the
horizon's steps, the evaluated success of the trial's policy, and whether its model was rebuilt exactly; and the
first trial that the setting would search again (``null``: none, the run is the same with it). The rows go to
``benchmarks/results/spread_keep.json`` under ``KEY-keep<q>``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from _results import changed_runs, merge_entry, replay_parser  # benchmarks/_results.py, beside this

from pilco_casadi.learning import read_run, widening_costs

RESULTS = Path(__file__).resolve().parent / "results"


def replay(folder: Path, keep: float) -> dict:
    """The replay of one run folder: its trials searched from the wider start, and where ``keep`` first fires."""
    ck, scenario, _ = read_run(folder)
    if scenario.solved_spread_keep is not None:
        raise SystemExit(f"{folder}: the run was made with solved_spread_keep already; replay runs made without it")
    if scenario.widen_swing_up:
        raise SystemExit(f"{folder}: the run widened its swing-ups within their trials (widen_swing_up), whose "
                         f"searches the keep rule judges against the swing-up, not the policy before it; replay runs "
                         f"without it")
    judged = scenario.replace(solved_spread_keep=keep)
    widened = []
    for r in ck.records:
        spread = r.get("search_spread")
        if r["kind"] != "learned" or spread is None or spread == scenario.start_spread:
            continue
        steps = r.get("horizon_steps") or scenario.steps
        before, after, exact = widening_costs(folder, r["index"])
        widened.append({"trial": r["index"], "before": round(before, 4), "after": round(after, 4),
                        "rise_share": round((after - before) / steps, 4), "success_rate": r.get("success_rate"),
                        "kept": judged.keeps_swing_up(before, after, steps), "exact": exact})
    return {"run": folder.name, "trials": len(ck.records), "widened": widened,
            "changes_at": next((w["trial"] for w in widened if not w["kept"]), None)}


def main(argv: list[str] | None = None) -> int:
    p = replay_parser(__doc__, "cartpole-hardware-seeds80-119")
    p.add_argument("--keep", type=float, required=True, help="Scenario.solved_spread_keep to replay, in (0, 1]")
    args = p.parse_args(argv)
    rows = [replay(folder, args.keep) for folder in args.runs]
    for row in rows:
        at = "unchanged" if row["changes_at"] is None else f"changes at trial {row['changes_at']}"
        rises = ", ".join(f"{w['trial']}: {w['before']:.2f} -> {w['after']:.2f}" for w in row["widened"])
        print(f"{row['run']}: {at} of {row['trials']}" + (f"; from the start, {rises}" if rises else ""))
    rises = sorted(w["rise_share"] for r in rows for w in r["widened"] if w["kept"])
    retrained = sum(not w["exact"] for r in rows for w in r["widened"])
    if retrained:  # TrialModel.exact: a sparse model of a run that did not save its inducing inputs
        print(f"{retrained} trial model(s) trained again from their hyperparameters: their costs are close to the "
              f"runs', not equal")
    print(changed_runs(rows, f"solved_spread_keep = {args.keep:g}")
          + (f"; the searches kept rose by at most {rises[-1]:.3f} of the horizon" if rises else ""))
    merge_entry(RESULTS / "spread_keep.json", f"{args.key}-keep{args.keep:g}", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
