"""A FITC training started from the previous model's inducing inputs, against the default start, on the data of
finished learning runs (``SparseGPSettings.warm_inducing``).

For each learned trial K given (whose model was FITC, after another FITC model at trial K - 1), the model of trial K
is trained on the run's data of the trials before K four ways: from the default start (the subset training and
the farthest-point inducing inputs) with the run's ``max_iter`` (150 by default; the row names it ``default``
and ``warm_150`` whatever it is), which is the run's own training (the row says whether it gave the run's model
again, hyperparameters and inducing inputs), and with 50; and from trial K - 1's saved inducing inputs and
hyperparameters (``prediction_{K-1}.npz``) with the run's ``max_iter`` and with 50 iterations. Each row holds
the training objective (the sum of the outputs' negative log marginal likelihoods with the penalty; lower is
better), the iterations and the wall time, and the mean negative log predictive density of trial K's own
transitions (data none of the models saw; lower is better). The rows go to ``benchmarks/results/fitc_warm.json``,
one entry per run.

Usage::

    python3 benchmarks/fitc_warm.py runs/benchmark/pendubot-learn-seed28 --trials 12 16 20 24 28

About 1-2 minutes per trial at n = 800-1100 on one core; it is not part of the test suite.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the pilco-casadi command, before NumPy loads

import numpy as np  # noqa: E402
from _results import merge_entry  # noqa: E402  (benchmarks/_results.py, beside this script)

from pilco_casadi.gp.fitc import SparseGPModel, fit_sparse_gp  # noqa: E402
from pilco_casadi.learning import read_run, trial_model  # noqa: E402
from pilco_casadi.learning.objective import training_data  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def held_out_nlpd(model: SparseGPModel, X: np.ndarray, Y: np.ndarray) -> float:
    """Mean negative log predictive density of the targets ``Y`` at ``X`` (per transition, summed over outputs)."""
    mean, var = model.predict(X, include_noise=True)
    return float(np.mean(np.sum(0.5 * (np.log(2 * np.pi * var) + (Y - mean) ** 2 / var), axis=1)))


def compare(folder: Path, k: int) -> dict:
    """The four trainings of trial ``k``'s model (see the module docstring)."""
    ck, scenario, settings = read_run(folder)
    X, Y = training_data(scenario, ck.trajectories[:k])
    Xk, Yk = training_data(scenario, ck.trajectories[: k + 1])
    Xk, Yk = Xk[X.shape[0]:], Yk[X.shape[0]:]  # trial k's transitions (training_data keeps the trials' order)
    models = [trial_model(folder, j) for j in (k - 1, k)]  # the models the run trained, rebuilt from its files
    if not all(isinstance(m.gp, SparseGPModel) for m in models):
        raise SystemExit(f"{folder}: trial {k}'s model or trial {k - 1}'s is not FITC (n = {X.shape[0]})")
    if not all(m.exact for m in models):
        raise SystemExit(f"{folder}: its prediction files hold no inducing inputs (a run before they were saved)")
    prev, run = (m.gp for m in models)
    log_hyp_prev, inducing_prev = prev.log_hyp_, prev.inducing_
    base = settings.model.sparse
    ways = {"default": (base, None), "default_50": (dataclasses.replace(base, max_iter=50), None),
            "warm_150": (dataclasses.replace(base, warm_inducing=True), inducing_prev),
            "warm_50": (dataclasses.replace(base, warm_inducing=True, max_iter=50), inducing_prev)}
    row: dict = {"trial": k, "n": int(X.shape[0])}
    for name, (sparse, inducing) in ways.items():
        t0 = time.perf_counter()
        model, result = fit_sparse_gp(X, Y, log_hyp_prev, sparse, inducing)
        row[name] = {"objective": float(result.objective), "iterations": int(result.iterations),
                     "wall_s": round(time.perf_counter() - t0, 2), "held_out_nlpd": held_out_nlpd(model, Xk, Yk)}
        if name == "default":  # the run's own training again: its model, bit for bit
            row["default_is_the_runs"] = bool(np.array_equal(model.log_hyp_, run.log_hyp_)
                                              and np.array_equal(model.inducing_, run.inducing_))
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="run folder of a learning run whose models were FITC")
    p.add_argument("--trials", type=int, nargs="+", required=True, help="learned trials K to train again")
    args = p.parse_args(argv)
    rows = []
    for k in args.trials:
        row = compare(args.run, k)
        rows.append(row)
        print(f"trial {k} (n = {row['n']}): " + "; ".join(
            f"{name} {row[name]['objective']:.1f} in {row[name]['wall_s']:.1f} s, held-out NLPD "
            f"{row[name]['held_out_nlpd']:.3f}" for name in ("default", "default_50", "warm_150", "warm_50")),
            flush=True)
    entry = {"run": args.run.name, "rows": rows,
             "machine": dict(cpus=os.cpu_count(), python=platform.python_version(),
                             load_avg_1min=os.getloadavg()[0])}
    merge_entry(RESULTS / "fitc_warm.json", args.run.name, entry)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
