"""The LQR hand-over (issue 15), judged on the policies of finished runs: the same policies with and without it.

For every learned trial of every run folder given, the trial's policy (rebuilt from the run's saved parameters)
and the hybrid of that policy with the hand-over on the trial's own model
(:func:`pilco_casadi.learning.handover.lqr_handover`, built from the data of the trials before it, as the learner
builds it) each run the same 20 fresh rollouts (the evaluation Generator of the run's seed, so the plain policy's
share equals the ``success_rate`` the run recorded when it evaluated). Per run: the success of every trial's
policy both ways, and the experience after which the policy was first robust (success >= 0.9) both ways.

This judges the hand-over as a wrapper of policies learned without it; in a run with ``handover.mode = "lqr"``
the trials themselves run the hybrid, so their data, and the later policies, differ.

Usage::

    python3 benchmarks/handover.py /tmp/bench/robust/cartpole-*seed1? --key cartpole_robust_sweep

writes ``benchmarks/results/handover.json`` (one entry per --key).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the pilco-casadi command, before NumPy loads

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import merge_entry  # noqa: E402

from pilco_casadi.learning import handover as _handover  # noqa: E402
from pilco_casadi.learning.evaluation import evaluation_generator, is_robust, success_rate  # noqa: E402
from pilco_casadi.learning.learner import TrialRecord  # noqa: E402
from pilco_casadi.learning.runs import read_run, trial_model  # noqa: E402
from pilco_casadi.moments.horizon import controller_function  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def judge_run(run: Path, rollouts: int, settings: _handover.HandoverSettings) -> dict:
    """Every learned trial's policy of one run, with and without the hand-over, over the same fresh rollouts."""
    ck, scenario, run_settings = read_run(run)
    records = ck.records
    trials = []
    for rec in records:
        if rec["kind"] != "learned" or not (run / f"prediction_{rec['index']:02d}.npz").is_file() or not (
                TrialRecord.from_dict(rec).whole_horizon(scenario.steps)):  # a shorter trial of a curriculum
            continue
        tm = trial_model(run, rec["index"])
        plain = controller_function(tm.structure, tm.theta, scenario.u_max)
        t0 = time.perf_counter()
        ho = _handover.lqr_handover(scenario, tm.gp, settings)
        ev_plain = success_rate(scenario, plain, evaluation_generator(run_settings.seed), rollouts)
        entry = {"trial": rec["index"], "experience_s": rec["experience_s"], "solved": rec["solved"],
                 "recorded_success": rec.get("success_rate"), "plain": ev_plain.rate}
        if isinstance(ho, str):
            entry.update(hybrid=ev_plain.rate, handover=ho)
        else:
            hybrid = _handover.hybrid_policy(plain, ho, scenario)
            ev = success_rate(scenario, hybrid, evaluation_generator(run_settings.seed), rollouts)
            steps = [_handover.handover_steps(ho, scenario, tr.observed) for tr in ev.trajectories]
            entry.update(hybrid=ev.rate, handover=ho.summary(), lqr_steps_median=statistics.median(steps))
        entry["wall_s"] = time.perf_counter() - t0
        trials.append(entry)
        print(f"  {run.name} trial {rec['index']:2d}: plain {entry['plain']:.2f}, hybrid {entry['hybrid']:.2f}"
              + ("" if isinstance(ho, str) else f" (LQR level {ho.level:.3g})") + (f"; {ho}" if isinstance(ho, str)
                                                                                     else ""), flush=True)

    def first_robust(key: str) -> float | None:
        return next((t["experience_s"] for t in trials if is_robust(t[key])), None)

    return {"run": str(run), "scenario": scenario.name, "seed": run_settings.seed, "trials": trials,
            "experience_to_robust_plain_s": first_robust("plain"),
            "experience_to_robust_hybrid_s": first_robust("hybrid"),
            "final_plain": trials[-1]["plain"] if trials else None,
            "final_hybrid": trials[-1]["hybrid"] if trials else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (each with checkpoint.json)")
    ap.add_argument("--key", required=True, help="the entry of results/handover.json to write")
    ap.add_argument("--rollouts", type=int, default=20)
    ap.add_argument("--region", type=float, default=_handover.HandoverSettings.region)
    args = ap.parse_args(argv)
    settings = _handover.HandoverSettings(mode="lqr", region=args.region)
    runs = [judge_run(run, args.rollouts, settings) for run in args.runs]
    robust_plain = sum(r["experience_to_robust_plain_s"] is not None for r in runs)
    robust_hybrid = sum(r["experience_to_robust_hybrid_s"] is not None for r in runs)
    entry = {"command": " ".join(["python3", "benchmarks/handover.py", *map(str, args.runs), "--key", args.key,
                                  "--rollouts", str(args.rollouts), "--region", str(args.region)]),
             "machine": platform.node(), "rollouts": args.rollouts, "settings": vars(settings), "runs": runs,
             "robust_plain": f"{robust_plain}/{len(runs)}", "robust_hybrid": f"{robust_hybrid}/{len(runs)}"}
    merge_entry(RESULTS / "handover.json", args.key, entry)
    print(f"robust without the hand-over: {entry['robust_plain']}, with it: {entry['robust_hybrid']}")
    for r in runs:
        print(f"  {r['scenario']} seed {r['seed']}: robust after {r['experience_to_robust_plain_s']} s plain, "
              f"{r['experience_to_robust_hybrid_s']} s hybrid; final policy {r['final_plain']} -> {r['final_hybrid']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
