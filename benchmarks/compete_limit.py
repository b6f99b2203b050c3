"""Which finished runs would a compete limit change? A replay of their records, without making them again.

A compete limit (``StallSettings.compete_limit`` with ``compete_close``) changes a run only from the first learned
trial whose search on a stall it turns into a fresh restart; up to there the run with the limit is the run without
it, bit for bit (:func:`pilco_casadi.learning.learner.compete_limit_trial`). So the records of runs made without the
limit say which runs a limit would change, and where: the others are the same runs, with the same figures, and only
the changed ones need to be made again with the limit.

Usage::

    python3 benchmarks/compete_limit.py --limit 2 --close 0.25 --key cartpole-seeds70-79 \
        runs/benchmark/cartpole-learn-seeds70-stop1-seed*

For every run folder: the learned trial at which the limit would first restart the search (``null``: none, the
run is the same with the limit) and the current policy's winning margins over the fresh searches
(``TrialRecord.compete_gap``) in its competing searches. The rows go to ``benchmarks/results/compete_limit.json``
under ``KEY-limit<L>-close<C>`` (``--key`` names the runs replayed, so replays of other runs keep their own
rows).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from _results import changed_runs, merge_entry, replay_parser  # benchmarks/_results.py, beside this

from pilco_casadi.learning.checkpoint import read_checkpoint
from pilco_casadi.learning.learner import TrialRecord, compete_limit_trial
from pilco_casadi.learning.scenarios import Scenario
from pilco_casadi.learning.settings import EvaluationSettings, LearnSettings, StallSettings

RESULTS = Path(__file__).resolve().parent / "results"


def replay(folder: Path, limit: int, close: float) -> dict:
    """The replay of one run folder: where the limit would first fire (``changes_at``), and the run's margins."""
    ck = read_checkpoint(folder)
    # the stall rule and the limit read the stall and evaluation settings alone; runs of older layouts have them too
    saved = StallSettings(**ck.settings["stall"])
    if saved.compete_limit:
        raise SystemExit(f"{folder}: the run was made with a compete limit already; replay runs made without one")
    settings = LearnSettings(stall=dataclasses.replace(saved, compete_limit=limit, compete_close=close),
                             evaluation=EvaluationSettings(**ck.settings["evaluation"]))
    records = [TrialRecord.from_dict(r) for r in ck.records]
    steps = Scenario.from_dict(ck.scenario).steps
    return {"run": folder.name, "trials": len(records), "changes_at": compete_limit_trial(records, settings, steps),
            "compete_gaps": [round(r.compete_gap, 4) for r in records if r.compete_gap is not None]}


def main(argv: list[str] | None = None) -> int:
    p = replay_parser(__doc__, "cartpole-seeds20-79")
    p.add_argument("--limit", type=int, required=True, help="StallSettings.compete_limit to replay")
    p.add_argument("--close", type=float, default=StallSettings().compete_close,
                   help="StallSettings.compete_close to replay (default %(default)s)")
    args = p.parse_args(argv)
    StallSettings(mode="compete", compete_limit=args.limit, compete_close=args.close)  # a bad value is refused here
    rows = [replay(folder, args.limit, args.close) for folder in args.runs]
    for row in rows:
        at = "unchanged" if row["changes_at"] is None else f"changes at trial {row['changes_at']}"
        print(f"{row['run']}: {at} of {row['trials']}; margins {row['compete_gaps']}")
    print(changed_runs(rows, f"compete_limit = {args.limit}, compete_close = {args.close:g}"))
    merge_entry(RESULTS / "compete_limit.json", f"{args.key}-limit{args.limit}-close{args.close:g}", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
