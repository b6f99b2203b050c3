"""Settings of the learning loop side by side on the same seeds (issue 15): one row per scenario and seed, one column
per setting, from the run folders of finished sweeps.

Each setting is ``LABEL=DIR[,DIR...]``: the sweep folders (``pilco-casadi sweep ... --out DIR``) whose runs make it.
A run of a later folder replaces the run of the same scenario and seed of an earlier one, so a setting that only
changes a run once it fires can be measured on the seeds where it fires alone: with ``--stall K`` the script checks,
on the records of every run taken from an earlier folder, that restarts on a stall after K trials would not have
fired before that run ended (so the run with them is the same run, bit for bit), and refuses the table otherwise.

Usage::

    python3 benchmarks/levers.py --key cartpole_seeds_10_19 \\
        plain=/tmp/bench/robust handover=/tmp/bench/cartpole-ho \\
        handover+stall3=/tmp/bench/cartpole-ho,/tmp/bench/stall3-hw,/tmp/bench/stall3-cp --stall handover+stall3=3

writes ``benchmarks/results/levers.json`` (one entry per --key) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import merge_entry  # noqa: E402

from pilco_casadi.learning import checkpoint as _checkpoint  # noqa: E402
from pilco_casadi.learning.learner import TrialRecord, _stall  # noqa: E402
from pilco_casadi.learning.settings import LearnSettings, StallSettings  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _runs(folder: Path) -> dict[tuple[str, int], dict]:
    """(scenario, seed) -> the sweep's row of each finished run in one sweep folder, with its folder."""
    data = json.loads((folder / "sweep.json").read_text())
    out = {}
    for row in data["runs"]:
        if row.get("status") == "done":
            out[(row["scenario"], int(row["seed"]))] = {**row, "folder": str(folder)}
    return out


def _stall_fires(run_dir: Path, k: int) -> str | None:
    """Whether restarts on a stall after k trials would have fired in this run before it ended."""
    records = [TrialRecord.from_dict(r) for r in _checkpoint.read_checkpoint(run_dir).records]
    settings = LearnSettings(stall=StallSettings(trials=k))
    for i in range(1, len(records)):
        why = _stall(records[:i], settings)
        if why:
            return f"before trial {i}: {why}"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("settings", nargs="+", help="LABEL=DIR[,DIR...]")
    ap.add_argument("--key", required=True)
    ap.add_argument("--stall", action="append", default=[], help="LABEL=K: check runs taken from earlier folders")
    args = ap.parse_args(argv)
    stall = {lab: int(k) for lab, k in (s.split("=", 1) for s in args.stall)}
    table: dict[str, dict] = {}
    for spec in args.settings:
        label, dirs = spec.split("=", 1)
        folders = [Path(d) for d in dirs.split(",")]
        merged: dict[tuple[str, int], dict] = {}
        for i, folder in enumerate(folders):
            for key, row in _runs(folder).items():
                merged[key] = {**row, "replaced_from": i > 0}
        if label in stall:
            for key, row in merged.items():
                if not row["replaced_from"]:
                    fires = _stall_fires(Path(row["folder"]) / row["run"], stall[label])
                    if fires:
                        raise SystemExit(f"{label}: {key} would restart on a stall {fires}; run it with the setting")
        table[label] = {f"{sc}/{seed}": row for (sc, seed), row in sorted(merged.items())}
    summary = {}
    for label, rows in table.items():
        per_scenario: dict[str, list] = {}
        for row in rows.values():
            per_scenario.setdefault(row["scenario"], []).append(row)
        summary[label] = {}
        for sc, rs in per_scenario.items():
            robust = [float(r["experience_to_robust_s"]) for r in rs if r.get("experience_to_robust_s") is not None]
            summary[label][sc] = {
                "robust": f"{len(robust)}/{len(rs)}",
                "median_experience_to_robust_s": statistics.median(robust) if robust else None,
                "median_wall_s": statistics.median(float(r["wall_s"]) for r in rs),
                "failed_seeds": sorted(int(r["seed"]) for r in rs if r.get("experience_to_robust_s") is None),
                "experience_to_robust_s": {int(r["seed"]): r.get("experience_to_robust_s") for r in rs},
                "final_success_rate": {int(r["seed"]): r.get("success_rate") for r in rs},
            }
    entry = {"command": " ".join(["python3", "benchmarks/levers.py", *(argv or sys.argv[1:])]), "summary": summary,
             "runs": table}
    merge_entry(RESULTS / "levers.json", args.key, entry)
    for label, per in summary.items():
        for sc, s in per.items():
            print(f"{label:18s} {sc:18s} robust {s['robust']:5s} median {s['median_experience_to_robust_s']} s, "
                  f"wall {s['median_wall_s']:.0f} s, failed {s['failed_seeds']}; {s['experience_to_robust_s']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
