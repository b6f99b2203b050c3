"""Which finished runs would ``Scenario.solved_spread_cost`` change? A replay on their folders, without making them
again.

With ``solved_spread_cost = c`` a solved learned trial starts the wider search of ``solved_start_spread`` only when
its policy is predicted at a cost of at most ``c`` times its horizon's steps. The rule decides only where the
wider search starts, so a run made without it is the run with it up to the trial after the first one that started
the wider search without it; when that trial starts it with the rule too, the run is the same throughout
(:func:`pilco_casadi.learning.learner.widening_trial` replays the records as the learner decides).

Usage::

    python3 benchmarks/spread_cost.py --cost 0.5 --key cartpole-hardware-seeds80-139 \\
        runs/benchmark/cartpole-hardware-learn-seeds130-seed*

For every run folder: the trial that started the wider search without the rule (``null``: none did), its predicted
cost as a share of its horizon's steps, its evaluated success, whether the rule starts the wider search there too,
and the first trial the rule changes (``null``: none, the run is the same with it). The trials after that one say
nothing of the run with the rule: they were searched from the wider start. The rows go to
``benchmarks/results/spread_cost.json`` under ``KEY-cost<c>``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from _results import changed_runs, merge_entry, replay_parser  # benchmarks/_results.py, beside this

from pilco_casadi.learning import read_run
from pilco_casadi.learning.learner import TrialRecord, widening_trial

RESULTS = Path(__file__).resolve().parent / "results"


def replay(folder: Path, cost: float) -> dict:
    """The replay of one run folder: where it started the wider search, and where ``cost`` would."""
    ck, scenario, _ = read_run(folder)
    if scenario.solved_start_spread is None:
        raise SystemExit(f"{folder}: the run has no wider search (solved_start_spread); nothing to replay")
    if scenario.solved_spread_cost is not None:
        raise SystemExit(f"{folder}: the run was made with solved_spread_cost already; replay runs made without it")
    ruled = scenario.replace(solved_spread_cost=cost)  # checks the share
    records = [TrialRecord.from_dict(r) for r in ck.records]
    made = widening_trial(scenario, records)
    row: dict = {"run": folder.name, "trials": len(records), "widened_at": None, "predicted_share": None,
                 "success_rate": None, "rule_widens": None, "changes_at": None}
    if made is None:
        return row
    share = None if made.predicted_cost is None else round(made.predicted_cost / made.horizon(scenario.steps), 4)
    # the records up to the trial that started it are those of the run with the rule
    judged = widening_trial(ruled, records[:made.index + 1])
    widens = judged is not None and judged.index == made.index
    row.update(widened_at=made.index, predicted_share=share, success_rate=made.success_rate, rule_widens=widens,
               changes_at=made.index + 1 if not widens and made.index + 1 < len(records) else None)
    return row


def main(argv: list[str] | None = None) -> int:
    p = replay_parser(__doc__, "cartpole-hardware-seeds80-139")
    p.add_argument("--cost", type=float, required=True, help="Scenario.solved_spread_cost to replay, in (0, 1]")
    args = p.parse_args(argv)
    rows = [replay(folder, args.cost) for folder in args.runs]
    for row in rows:
        if row["widened_at"] is None:
            print(f"{row['run']}: unchanged, never searched wider in {row['trials']} trials")
            continue
        at = "unchanged" if row["changes_at"] is None else f"changes at trial {row['changes_at']}"
        share = "not predicted" if row["predicted_share"] is None else f"predicted at {row['predicted_share']:.3f}"
        print(f"{row['run']}: {at} of {row['trials']}; searched wider after trial {row['widened_at']} ({share} of "
              f"the horizon, evaluated {row['success_rate']}), " + ("which the rule does too" if row["rule_widens"]
                                                                   else "which the rule does not"))
    print(changed_runs(rows, f"solved_spread_cost = {args.cost:g}"))
    merge_entry(RESULTS / "spread_cost.json", f"{args.key}-cost{args.cost:g}", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
