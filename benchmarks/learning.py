"""Learning benchmark: the learning loop over several seeds per scenario, run as a sweep on Dask.

Two sets of settings (``--defaults``): ``learn``, those of ``pilco-casadi learn SCENARIO --stop-when-solved``
(every learned policy judged over 20 fresh rollouts, the run stopped at its first robust one, the LQR hand-over,
restarts after 3 stuck trials: :func:`pilco_casadi.cli.learn_defaults`; the scenario's own search settings, such as
the cart-pole's wider start of the search, ``start_spread``, and its own learn defaults, ``Scenario.learn_defaults``,
two searches per trial for ``cartpole-hardware``, a compete limit for ``cartpole``), the default, and ``paper``,
the paper's Algorithm 1 (the policies judged after the run, stopped at the first solved trial, the search
predicting from the scenario's S0 itself, one search per trial). ``--set KEY=VALUE`` changes a setting as in
``pilco-casadi sweep`` (``--set starts.n=2``); give such runs a ``--tag``.

For every scenario and seed: solved or not, experience to solve and to robust success (s of plant interaction up
to the first solved trial, and up to the first learned trial whose policy solves at least 90 % of 20 fresh
rollouts, random trials included), wall time of the run and of each policy search, predicted and actual cost per
trial, and the success rate of the final policy over 20 fresh rollouts from p(x0). The runs are the tasks of one
:func:`pilco_casadi.sweep.run_sweep` (one run per worker process, resumable, finished runs never repeated); this
script only turns its options into the sweep's setting and its rows into ``benchmarks/results/learning.json``
(merged per scenario and tag, so scenarios can be run separately) and
``benchmarks/results/learning_<scenario><tag>_calibration.png`` for the first seed.

Every run's final policy is also judged over 20 *held-out* rollouts, from start states that no decision of the
run saw (``numpy.random.default_rng(HELD_OUT_SEED_OFFSET + seed)``): a run stopped at its first policy with 18 of
20 successes was selected on those 20, so its rate there is biased upwards; the held-out rate is not. An entry of a
scenario of the issue's table (:data:`TARGETS`) also says which of its targets the runs meet: robust runs out of
all, the lowest held-out success of the robust runs' final policies, the median experience to a robust policy and
the median wall time of a run. With ``--set stop_rate=R`` (``LearnSettings.stop_rate``, R other than 0.9) a run goes
on past its first robust policy to one that solves R of the 20, and the figures judge the policy it ends with: a
run counts as robust when that one is, after the run's whole experience (:func:`judged_experience`).

Usage::

    python3 benchmarks/learning.py cartpole cartpole-hardware --seeds 20 21 22 23 24 25 26 27 28 29
    python3 benchmarks/learning.py cartpole --seeds 20 21 22 23 24 --set starts.n=2 --tag=-starts2
    python3 benchmarks/learning.py cartpole --seeds 0 1 2 3 4 5 6 7 8 9 --defaults paper
    python3 benchmarks/learning.py pendubot --seeds 0 1 2 3 4 --workers 2 --stall-trials 5 --tag=-stall5 \
        --defaults paper
    python3 benchmarks/learning.py cartpole --seeds 0 1 2 3 4 5 6 7 8 9 --workers 2 --compare-serial \
        --defaults paper
    python3 benchmarks/learning.py --table cartpole-learn cartpole-hardware-learn
    python3 benchmarks/learning.py --pool cartpole-hardware-learn-starts2 cartpole-hardware-learn-seeds30-starts2

The result key of an entry is ``<scenario>-learn<tag>`` for ``--defaults learn`` and ``<scenario><tag>`` for
``--defaults paper``; ``--table KEY ...`` prints the entries' rows as a Markdown table (the README's) and runs
nothing; ``--pool KEY ...`` prints one line of figures over the runs of several entries together. The run
folders are ``RUNS/<scenario>-learn<tag>-seed<S>`` and ``RUNS/<scenario><tag>-seed<S>``
(``--runs``, default ``runs/benchmark``); a folder that
holds a finished run of the same settings is taken as it is, and an interrupted one continues from its last
complete trial (the same command again continues a benchmark that was stopped). ``--scheduler ADDRESS`` runs the
sweep on a cluster of one's own instead of a local one of ``--workers`` processes (default 1: one run after
another, in a worker process).

``--compare-serial`` measures the sweep itself: the same runs first one after another in this process
(:func:`pilco_casadi.sweep.run_task`, the work of a sweep's task without Dask), then as a sweep on ``--workers``
local workers, into fresh folders under ``RUNS/compare-<scenario>/``; it checks that both give the same trials
bit for bit and writes the wall times, their ratio and the scheduler's overhead per run to
``benchmarks/results/sweep_<scenario>.json``.

This takes hours for the paper's scenarios; it is not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the pilco-casadi command, before NumPy loads

import numpy as np

from pilco_casadi._util.files import atomic_write_text
from pilco_casadi.cli import learn_defaults
from pilco_casadi.learning import ROBUST_RATE, LearnSettings
from pilco_casadi.learning import checkpoint as ckpt
from pilco_casadi.learning.evaluation import success_rate
from pilco_casadi.learning.runs import load_policy, trial_policy
from pilco_casadi.sweep import RunSpec, Setting, SweepSpec, job_of, parse_settings, run_sweep, run_task

RESULTS = Path(__file__).resolve().parent / "results"
ROLLOUTS = 20


HELD_OUT_SEED_OFFSET = 30_000
"""The held-out rollouts of a run with seed S use ``default_rng(HELD_OUT_SEED_OFFSET + S)`` (the run's own
evaluation uses :func:`pilco_casadi.learning.evaluation.evaluation_generator`, 10 000 + S)."""

TARGETS: dict[str, dict[str, float]] = {
    "cartpole": {"min_success": 0.95, "max_median_experience_s": 12.0, "max_median_wall_s": 60.0},
    "cartpole-hardware": {"min_success": 0.95, "max_median_experience_s": 17.5, "max_median_wall_s": 60.0},
    "pendubot": {"min_success": 0.9, "max_median_experience_s": 60.0, "max_median_wall_s": 600.0},
    "double-pendulum": {"min_success": 0.9, "max_median_experience_s": 30.0, "max_median_wall_s": 600.0},
}
"""The targets of the reliability issue per scenario: every run robust, every robust run's final policy at least
``min_success`` over 20 fresh rollouts, the median experience to a robust policy and the median wall time of a
run at most the given ones (each on at least 5 seeds that nothing was tuned on)."""

PAPER_DEFAULTS = {"optimizer": "lbfgs", "max_iter": 150, "max_search_time": 600.0, "stall_trials": 0}
"""The values of the options that ``--defaults paper`` always passes (those of the runs before the sweep)."""


def options_of(args: argparse.Namespace) -> dict:
    """The search and stall options in force: those given, and for ``--defaults paper`` the paper's for the rest
    (None: the learn command's)."""
    options = {k: getattr(args, k) for k in PAPER_DEFAULTS}
    if args.defaults == "paper":
        options = {k: PAPER_DEFAULTS[k] if v is None else v for k, v in options.items()}
    return options


def setting_of(args: argparse.Namespace) -> Setting:
    """The sweep's setting of the options: for ``--defaults paper`` the settings of the benchmark runs before the
    sweep existed; for ``--defaults learn`` only the options given, on top of those of ``pilco-casadi learn``."""
    options = options_of(args)
    changes: list[tuple[str, object]] = []
    for key, option in (("search.method", "optimizer"), ("search.max_iter", "max_iter"),
                        ("search.max_time_s", "max_search_time")):
        if options[option] is not None:
            changes.append((key, options[option]))
    changes.append(("stop_when_solved", not args.all_trials))
    if options["stall_trials"] is not None:
        changes.append(("stall.trials", options["stall_trials"]))
    for key, value in (("trials", args.trials), ("centres", args.centres), ("b0", args.b0)):
        if value is not None:
            changes.append((key, value))
    if args.defaults == "paper":  # the paper's objective: the prediction starts from p(x0) itself
        changes.append(("start_spread", 1.0))
    if args.set:
        given = parse_settings(list(args.set))
        if len(given) != 1:
            raise SystemExit("--set: one value per key here (one setting per benchmark entry)")
        changes += list(given[0].changes)
    return Setting(tuple(changes), label_of(args))


def label_of(args: argparse.Namespace) -> str:
    """The setting's label (run folders ``<scenario>-<label>-seed<S>``)."""
    return ("learn" + args.tag) if args.defaults == "learn" else args.tag.lstrip("-")


def key_of(name: str, args: argparse.Namespace) -> str:
    """The entry's key in ``learning.json``."""
    return name + ("-learn" if args.defaults == "learn" else "") + args.tag


def spec_of(name: str, args: argparse.Namespace, out: Path) -> SweepSpec:
    """The sweep of the entry's runs into ``out``: from the learn command's defaults with the scenario's own
    (``Scenario.learn_defaults``) for ``--defaults learn``, from the paper's for ``--defaults paper``."""
    learn = args.defaults == "learn"
    return SweepSpec([name], list(args.seeds), [setting_of(args)], out,
                     base=learn_defaults(ROLLOUTS) if learn else LearnSettings(), rollouts=ROLLOUTS,
                     scenario_defaults=learn)


def held_out_success(run: RunSpec) -> float | None:
    """The final policy's success over 20 held-out rollouts (None without a ``policy.casadi``)."""
    path = run.run_dir / "policy.casadi"
    return held_out_evaluation(run.scenario, run.seed, load_policy(path)).rate if path.is_file() else None


def held_out_evaluation(scenario, seed: int, policy):
    """A policy's 20 held-out rollouts of the run with seed ``seed`` (the same start states and noise for every
    policy of the run): :func:`pilco_casadi.learning.evaluation.success_rate`'s PolicyEvaluation."""
    return success_rate(scenario, policy, np.random.default_rng(HELD_OUT_SEED_OFFSET + seed), ROLLOUTS)


def stopping_points(trials: list[dict]) -> list[int]:
    """The learned trials at which a run with some stop rate R >= :data:`ROBUST_RATE` would have stopped (the first
    one whose evaluation reached R): each trial whose success rate is at least the robust one and above every earlier
    trial's, by index into ``trials``."""
    points, best = [], -1.0
    for i, t in enumerate(trials):
        rate = t.get("success_rate")
        if t["kind"] == "learned" and rate is not None and rate >= ROBUST_RATE and rate > best:
            points.append(i)
            best = rate
    return points


def held_out_at(run: RunSpec, trials: list[dict], held_out: float | None) -> dict[str, float]:
    """For a run with a stop rate other than the robust one: the held-out success of the policy of each of its
    :func:`stopping_points`, by trial index, each rebuilt from the run folder (:func:`pilco_casadi.learning.
    trial_policy`; ``held_out`` for the run's final policy). A run with a lower stop rate is the same run up to
    where it stops, so these are its held-out figures too (``--at R``)."""
    out = {}
    last = max((i for i, t in enumerate(trials) if t["kind"] == "learned"), default=None)
    for i in stopping_points(trials):
        out[str(i)] = held_out if i == last else held_out_evaluation(run.scenario, run.seed,
                                                                     trial_policy(run.run_dir, i)).rate
    return out


def stop_view(data: dict, rate: float) -> dict:
    """``learning.json`` data as if the runs of each entry with a stop rate at least ``rate`` had stopped at their
    first policy that reached ``rate`` (``--at R``; R = 0.9: the learn defaults, the same runs up to there): such a
    run counts as robust after the experience up to there, with the held-out success of that policy
    (``held_out_at``). A run that never reached ``rate`` would have run to its end, as it did, and is judged as its
    entry judges it (by its final policy). The targets are judged again on the runs so viewed; their wall times stay
    those of the whole runs, which went on past the stop viewed (an upper bound). The other entries are left as they
    are."""
    out = {}
    for key, entry in data.items():
        stop = entry.get("stop_rate")
        if stop in (None, ROBUST_RATE) or stop < rate or any("held_out_at" not in r for r in entry["runs"]):
            out[key] = entry
            continue
        runs = []
        for r in entry["runs"]:
            at = next((i for i in stopping_points(r["trials"]) if r["trials"][i]["success_rate"] >= rate), None)
            if at is None:  # it never stopped: it ran to its end, as the run did, and is judged by its final policy
                runs.append({**r, "experience_to_robust_s": r["experience_s"] if r.get("final_robust") else None})
            else:
                runs.append({**r, "experience_to_robust_s": r["trials"][at]["experience_s"],
                             "held_out_success_20": r["held_out_at"][str(at)]})
        targets = entry.get("targets")
        out[key] = {**entry, "stop_rate": None, "runs": runs, "viewed_at": rate,
                    "targets": None if targets is None else targets_against(targets["target"], runs)}
    return out


def _median(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def judged_experience(run: dict, stop_rate: float | None = None) -> float | None:
    """The experience (s) up to the policy that a run's figures judge, None when the run counts as not robust.

    ``stop_rate`` is the entry's ``LearnSettings.stop_rate`` when its runs stop with ``stop_when_solved``, else None.
    The figures judge the first robust policy (None, :data:`ROBUST_RATE`: where a run of the learn defaults stops,
    and where the held-out success of a run stopped there is measured); with another stop rate a run stops
    elsewhere, and they judge the policy it ends with (the one whose held-out success is measured): the run's whole
    experience when that policy is robust."""
    if stop_rate is None or stop_rate == ROBUST_RATE:
        return run.get("experience_to_robust_s")
    return run["experience_s"] if run.get("final_robust") else None


def targets_of(name: str, runs: list[dict], stop_rate: float | None = None) -> dict | None:
    """The issue's targets of scenario ``name`` against the runs (None for a scenario without targets)."""
    target = TARGETS.get(name)
    return None if target is None else targets_against(target, runs, stop_rate)


def targets_against(target: dict, runs: list[dict], stop_rate: float | None = None) -> dict:
    """The targets ``target`` (a value of :data:`TARGETS`) against the runs, judged as :func:`judged_experience`
    judges them under ``stop_rate``."""
    robust = [r for r in runs if judged_experience(r, stop_rate) is not None]
    success = [r["held_out_success_20"] for r in robust]
    measured = {
        "robust": f"{len(robust)}/{len(runs)}",
        "min_success": min(success) if success and None not in success else None,
        "median_experience_s": _median([judged_experience(r, stop_rate) for r in robust]),
        "median_wall_s": _median([r["wall_s"] for r in runs]),
    }
    met = {
        "robust": len(runs) >= 5 and len(robust) == len(runs),
        "min_success": measured["min_success"] is not None and measured["min_success"] >= target["min_success"],
        "median_experience_s": len(robust) == len(runs) and measured["median_experience_s"] is not None
        and measured["median_experience_s"] <= target["max_median_experience_s"],
        "median_wall_s": measured["median_wall_s"] is not None
        and measured["median_wall_s"] <= target["max_median_wall_s"],
    }
    return {"target": target, "measured": measured, "met": met, "all_met": all(met.values())}


def _machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "load_avg_1min": os.getloadavg()[0]}


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def entry_of(rows: list[dict], result, args: argparse.Namespace, spec: SweepSpec) -> dict:
    """The ``learning.json`` entry of one scenario's rows."""
    run_of = {run.name: run for run in spec.runs}
    runs = []
    settings = spec.runs[0].settings
    stop_rate = settings.stop_rate if settings.stop_when_solved else None  # see judged_experience
    for row in rows:
        summary = json.loads((spec.out / row["run"] / "summary.json").read_text())
        held_out = held_out_success(run_of[row["run"]])
        trials = summary["trials"]
        searches = [t["search_wall_s"] for t in trials if t["kind"] == "learned"]
        runs.append({
            "seed": row["seed"], "solved": row["solved"], "experience_to_solve_s": row["experience_to_solve_s"],
            "experience_to_robust_s": row["experience_to_robust_s"], "wall_s": row["wall_s"],
            "experience_s": row["experience_s"], "final_robust": row["robust"],
            "reused": row["run"] in result.skipped, "resumed": bool(row.get("resumed_from")),
            "median_search_wall_s": statistics.median(searches) if searches else None,
            "success_rate_20": row["success_rate"], "success_rates": row.get("success_rates", {}),
            "held_out_success_20": held_out,
            **({} if stop_rate in (None, ROBUST_RATE) else
               {"held_out_at": held_out_at(run_of[row["run"]], summary["trials"], held_out)}),
            "worker": row["worker"], "attempts": row["attempts"],
            "trials": [{**{k: t[k] for k in ("kind", "experience_s", "predicted_cost", "actual_cost",
                                             "predicted_lost_s", "solved", "gp_wall_s", "search_wall_s",
                                             "search_iterations")}, "horizon_steps": t.get("horizon_steps"),
                        "success_rate": t.get("success_rate")}
                       for t in trials],
            "run_dir": str(spec.out / row["run"]),
        })
    solved = [r for r in runs if r["solved"]]
    judged = [judged_experience(r, stop_rate) for r in runs]
    return {
        "defaults": args.defaults, "changes": dict(spec.settings[0].changes), "stop_rate": stop_rate,
        # the scenario's own changes to the learn defaults under them (``Scenario.learn_defaults``), which ``changes``
        # does not show (a key of ``changes`` replaces the same key here): two searches per trial for
        # cartpole-hardware from 6721271 on
        "scenario_defaults": spec.runs[0].scenario.learn_defaults if spec.scenario_defaults else {},
        "settings": {**{k: getattr(args, k) for k in ("trials", "centres", "b0")}, **options_of(args)},
        "targets": targets_of(spec.scenarios[0], runs, stop_rate),
        "workers": result.workers, "cluster": result.cluster, "sweep": str(spec.out / "sweep.json"),
        "reused_seeds": [r["seed"] for r in runs if r["reused"]],
        "resumed_seeds": [r["seed"] for r in runs if r["resumed"] and not r["reused"]],
        "commit": _commit(), "machine": _machine(), "n_seeds": len(runs), "n_solved": len(solved),
        "n_robust": sum(r["experience_to_robust_s"] is not None for r in runs),  # a robust policy at some trial
        "n_judged_robust": sum(x is not None for x in judged),  # robust at the policy judged (judged_experience)
        "median_judged_experience_s": _median(judged),
        "median_experience_to_solve_s": (statistics.median([r["experience_to_solve_s"] for r in solved])
                                         if solved else None),
        "median_experience_to_robust_s": _median([r["experience_to_robust_s"] for r in runs]),
        "median_wall_s": statistics.median([r["wall_s"] for r in runs if r["wall_s"] is not None] or [0.0]),
        "median_search_wall_s": statistics.median(
            [r["median_search_wall_s"] for r in runs if r["median_search_wall_s"]] or [0.0]),
        "runs": runs,
    }


def calibration_plot(name: str, run_dir: Path) -> Path | None:
    from pilco_casadi import plotting
    from pilco_casadi.plants.trajectory import Trajectory

    preds = sorted(run_dir.glob("prediction_*.npz"))
    if not preds:
        return None
    last = preds[-1]
    index = int(last.stem.split("_")[1])
    p = np.load(last, allow_pickle=False)
    tr = Trajectory.load(run_dir / f"trial_{index:02d}.npz")
    path = RESULTS / f"learning_{name}_calibration.png"
    plotting.plot_cost_calibration(p["cost_mean"], np.sqrt(np.maximum(p["cost_var"], 0.0)), tr.costs, path=path,
                                   times=tr.times)
    return path


def benchmark(name: str, args: argparse.Namespace) -> None:
    spec = spec_of(name, args, Path(args.runs))
    result = run_sweep(spec, scheduler=args.scheduler, workers=None if args.scheduler else args.workers,
                       log=None if args.quiet else sys.stdout)
    if result.failed:
        raise SystemExit(f"{name}: run(s) failed: {', '.join(result.failed)}; the same command continues them")
    entry = entry_of(result.rows, result, args, spec)
    key = key_of(name, args)
    plot = calibration_plot(key, Path(entry["runs"][0]["run_dir"]))
    entry["calibration_plot"] = None if plot is None else str(plot.relative_to(RESULTS.parent.parent))
    out_file = RESULTS / "learning.json"
    # read just before writing: other scenarios may be benchmarked by other processes at the same time
    data = json.loads(out_file.read_text()) if out_file.exists() else {}
    data[key] = entry
    atomic_write_text(out_file, json.dumps(data, indent=2))
    print(f"{key}: {entry['n_solved']}/{entry['n_seeds']} solved, {entry['n_judged_robust']} robust, median "
          f"experience {entry['median_judged_experience_s']} s (to the policy judged: the first robust one, or with "
          f"a stop rate the final one), median wall {entry['median_wall_s']:.0f} s -> {out_file}")
    print(table([key], data))


def _s(value: float | None, unit: str = " s") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def table(keys: list[str], data: dict) -> str:
    """The Markdown table of the entries ``keys`` of ``learning.json`` ``data``: per entry its robust runs,
    median experience to a robust policy, held-out success of the final policies, median wall time, and the
    seeds that were not robust; targets met or missed for a scenario of :data:`TARGETS`."""
    viewed = any(data.get(key, {}).get("viewed_at") is not None for key in keys)  # a --at view: not all final
    policies = "policies judged (at the stop viewed)" if viewed else "final policies"
    lines = [f"| entry | seeds | robust | median experience to robust (range) | held-out success of the {policies} "
             "| median wall time of a run (range) | targets missed |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for key in keys:
        if key not in data:
            raise SystemExit(f"--table: no entry {key!r} in learning.json; it has {sorted(data)}")
        e = data[key]
        runs, stop_rate = e["runs"], e.get("stop_rate")
        exp = [x for x in (judged_experience(r, stop_rate) for r in runs) if x is not None]
        robust = [r for r in runs if judged_experience(r, stop_rate) is not None]
        wall = [r["wall_s"] for r in runs if r["wall_s"] is not None]
        held = [r.get("held_out_success_20") for r in runs]
        failed = [str(r["seed"]) for r in runs if judged_experience(r, stop_rate) is None]
        seeds = ",".join(str(r["seed"]) for r in runs)
        exp_text = "-" if not exp else f"{_s(statistics.median(exp))} ({min(exp):g}-{max(exp):g})"
        wall_text = "-" if not wall else f"{statistics.median(wall):.0f} s ({min(wall):.0f}-{max(wall):.0f})"
        held_text = ", ".join("-" if h is None else f"{h:g}" for h in held)
        robust_text = f"{len(robust)}/{len(runs)}" + (f" (not: {', '.join(failed)})" if failed else "")
        t = e.get("targets")
        missed = "-" if t is None else (", ".join(k for k, ok in t["met"].items() if not ok) or "none")
        lines.append(f"| `{key}` | {seeds} | {robust_text} | {exp_text} | {held_text} | {wall_text} | {missed} |")
    return "\n".join(lines)


def pooled(keys: list[str], data: dict, min_success: float = 0.95) -> str:
    """One line of figures over all runs of the entries ``keys`` together (entries of one setting on several seed
    ranges): runs, robust runs, robust runs whose final policy reaches ``min_success`` over the held-out rollouts,
    the mean held-out success over all runs (a run without a final policy counts 0), the median experience to a
    robust policy and the median wall time."""
    if len(set(keys)) != len(keys):
        raise SystemExit(f"--pool: an entry given twice: {keys}")
    runs, exp = [], []
    for key in keys:
        if key not in data:
            raise SystemExit(f"--pool: no entry {key!r} in learning.json; it has {sorted(data)}")
        runs += data[key]["runs"]
        exp += [judged_experience(r, data[key].get("stop_rate")) for r in data[key]["runs"]]
    if not runs:
        raise SystemExit(f"--pool: the entries {keys} hold no runs")
    robust = [r for r, x in zip(runs, exp, strict=True) if x is not None]
    held = [r.get("held_out_success_20") or 0.0 for r in runs]
    good = [r for r in robust if (r.get("held_out_success_20") or 0.0) >= min_success]
    wall = [r["wall_s"] for r in runs if r["wall_s"] is not None]
    exp = [x for x in exp if x is not None]
    seeds = sorted(r["seed"] for r in runs)
    spans = _spans(seeds)
    return (f"{len(runs)} runs (seeds {spans}): {len(robust)} robust, {len(good)} of them at least "
            f"{min_success:g} held out; mean held-out success {statistics.mean(held):.3f}; median experience to "
            f"robust {_s(statistics.median(exp)) if exp else '-'}; median wall time "
            + (f"{statistics.median(wall):.0f} s" if wall else "-"))


def _spans(seeds: list[int]) -> str:
    """``[20, 21, 22, 30, 30]`` -> ``"20-22, 30, 30"``: runs of consecutive seeds, every repeat shown."""
    parts: list[list[int]] = []
    for seed in seeds:
        if parts and seed == parts[-1][-1] + 1:
            parts[-1].append(seed)
        else:
            parts.append([seed])
    return ", ".join(f"{p[0]}-{p[-1]}" if len(p) > 1 else f"{p[0]}" for p in parts)


def _same_trials(a: Path, b: Path) -> bool:
    x, y = ckpt.read_checkpoint(a), ckpt.read_checkpoint(b)
    return x.complete_trials == y.complete_trials and x.rng_state == y.rng_state and np.array_equal(
        x.theta, y.theta) and all(np.array_equal(s.states, t.states) and np.array_equal(s.actions, t.actions)
                                  for s, t in zip(x.trajectories, y.trajectories))


def overhead(rows: list[dict]) -> dict:
    """The scheduler's overhead per run from the tasks' own start and end times: the gap between one task's end
    and the next task's start on the same worker (while runs were waiting), and from a task's end to the sweep
    having its result."""
    gaps = []
    by_worker: dict[str, list[dict]] = {}
    for r in rows:
        by_worker.setdefault(r["worker"], []).append(r)
    for mine in by_worker.values():  # every run was submitted at the start, so the next one was waiting
        mine.sort(key=lambda r: r["started_at"])
        gaps += [b["started_at"] - a["ended_at"] for a, b in zip(mine, mine[1:])]
    back = [r["received_at"] - r["ended_at"] for r in rows]
    inside = [r["task_wall_s"] - r["wall_s"] - r["evaluation_wall_s"] for r in rows]
    return {"median_dispatch_gap_s": statistics.median(gaps) if gaps else None, "dispatch_gaps_s": gaps,
            "median_result_return_s": statistics.median(back),
            "median_task_setup_s": statistics.median(inside),
            "per_run_s": (statistics.median(gaps) if gaps else 0.0) + statistics.median(back)}


def compare_serial(name: str, args: argparse.Namespace) -> None:
    """The same runs one after another in this process, then as a sweep on ``args.workers`` workers."""
    root = Path(args.runs) / f"compare-{name}{args.tag}"
    shutil.rmtree(root, ignore_errors=True)
    serial_spec, sweep_spec = spec_of(name, args, root / "serial"), spec_of(name, args, root / "sweep")
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    serial_rows = []
    for run in serial_spec.runs:
        serial_rows.append(run_task(job_of(serial_spec, run)))
        print(f"serial {run.name}: {serial_rows[-1]['task_wall_s']:.0f} s", flush=True)
    serial_wall = time.perf_counter() - t0
    result = run_sweep(sweep_spec, workers=args.workers, log=None if args.quiet else sys.stdout, plot=False)
    same = all(_same_trials(a.run_dir, b.run_dir) for a, b in zip(serial_spec.runs, sweep_spec.runs))
    data = {
        "scenario": name, "tag": args.tag, "seeds": list(args.seeds), "workers": args.workers,
        "serial_wall_s": serial_wall, "sweep_wall_s": result.wall_s, "sweep_startup_s": result.startup_s,
        "ratio": serial_wall / result.wall_s, "ratio_with_startup": serial_wall / (result.wall_s + result.startup_s),
        "identical_trials": same, "overhead": overhead(result.rows),
        "serial_task_wall_s": [r["task_wall_s"] for r in serial_rows],
        "sweep_task_wall_s": [r["task_wall_s"] for r in result.rows],
        "sum_sweep_task_wall_s": sum(r["task_wall_s"] for r in result.rows),
        "commit": _commit(),
        "machine": {**_machine(), "load_avg_before": load_before, "load_avg_after": os.getloadavg()},
    }
    out = RESULTS / f"sweep_{name}{args.tag}.json"
    atomic_write_text(out, json.dumps(data, indent=2))
    print(f"{name}: {len(args.seeds)} runs one after another {serial_wall:.0f} s, as a sweep on {args.workers} "
          f"workers {result.wall_s:.0f} s (+ {result.startup_s:.1f} s to start the cluster): ratio "
          f"{data['ratio']:.2f}; scheduler overhead {data['overhead']['per_run_s']:.2f} s per run; identical "
          f"trials: {same} -> {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenarios", nargs="*")
    ap.add_argument("--defaults", choices=["learn", "paper"], default="learn",
                    help="the settings of `pilco-casadi learn` (default) or the paper's Algorithm 1")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="a setting of every run, as `pilco-casadi sweep --set` (one value); use with --tag")
    report = ap.add_mutually_exclusive_group()
    report.add_argument("--table", nargs="+", metavar="KEY", default=None,
                        help="print the Markdown table of these entries of learning.json and run nothing")
    report.add_argument("--pool", nargs="+", metavar="KEY", default=None,
                    help="print one line of figures over all runs of these entries of learning.json together (one "
                    "setting measured on several seed ranges) and run nothing")
    ap.add_argument("--at", type=float, default=None, metavar="R",
                    help="with --table or --pool: judge the runs of entries with a stop rate of at least R as if they "
                    "had stopped at their first policy that reached R (0.9: where the learn defaults stop)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--trials", type=int, default=None, help="learned trials per run (default: the scenario's)")
    ap.add_argument("--centres", type=int, default=None)
    ap.add_argument("--b0", type=float, default=None, help="exploration weight of the first learned trial "
                    "(default: the scenario's); use with --tag, e.g. --b0 -0.5 --tag=-b05")
    ap.add_argument("--optimizer", choices=["lbfgs", "ipopt"], default=None)
    ap.add_argument("--max-iter", type=int, default=None)
    ap.add_argument("--max-search-time", type=float, default=None)
    ap.add_argument("--all-trials", action="store_true", help="do not stop at the first solved trial")
    ap.add_argument("--stall-trials", type=int, default=None, help="restart the policy search from a fresh "
                    "initial policy after this many learned trials with predicted costs within 0.5 (LearnSettings."
                    "stall.trials; 0: never; default: 3 with --defaults learn, 0 with paper); use with --tag")
    ap.add_argument("--runs", default="runs/benchmark")
    ap.add_argument("--quiet", action="store_true")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, help="worker processes of the local cluster (default 1)")
    where.add_argument("--scheduler", default=None, help="address of a running Dask scheduler")
    ap.add_argument("--compare-serial", action="store_true", help="time the runs one after another against the "
                    "sweep on --workers workers (-> results/sweep_<scenario>.json)")
    ap.add_argument("--tag", default="", help="suffix of the result key and the run folders, e.g. '-ipopt'")
    args = ap.parse_args()
    if args.at is not None and not (args.table or args.pool):
        ap.error("--at R: with --table or --pool only")
    if args.at is not None and not ROBUST_RATE <= args.at <= 1:
        ap.error(f"--at {args.at:g}: expected a stop rate in [{ROBUST_RATE}, 1] (a run judges a policy robust "
                 f"from {ROBUST_RATE} on, and its entry holds the held-out success of the policies from there)")
    if args.table or args.pool:
        data = json.loads((RESULTS / "learning.json").read_text())
        if args.at is not None:
            data = stop_view(data, args.at)
        print(table(args.table, data) if args.table else pooled(args.pool, data))
        return
    if not args.scenarios:
        ap.error("give at least one scenario (or --table KEY ... or --pool KEY ...)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    for name in args.scenarios:
        (compare_serial if args.compare_serial else benchmark)(name, args)


if __name__ == "__main__":
    main()
