"""The pictures of a learning run folder: its learning curve and its final trial."""

from __future__ import annotations

import json
from pathlib import Path

from pilco_casadi._util.files import read_verified
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.checkpoint import has_checkpoint, read_checkpoint
from pilco_casadi.learning.scenarios import Scenario
from pilco_casadi.plotting.progress import plot_learning_curve, plot_success_rate
from pilco_casadi.plotting.trajectories import plot_trajectory

__all__ = ["plot_run"]


def plot_run(run_dir: str | Path) -> list[Path]:
    """Write ``learning_curve.png``, ``final_trial.png`` and ``success_rate.png`` into a learning run's folder.

    Parameters
    ----------
    run_dir : a folder written by :class:`~pilco_casadi.learning.learner.Learner` (``summary.json`` and its
        checkpoint, which holds the scenario and the trajectories)

    Returns
    -------
    list of Path, the pictures written (the final trial only when the run has one; the success against experience,
    :func:`~pilco_casadi.plotting.progress.plot_success_rate`, only when the run judged its policies)

    Raises
    ------
    InvalidArgumentError
        When the folder holds no run.
    IntegrityError
        When ``summary.json`` or the checkpoint differs from what the run wrote (its ``manifest.json``).
    """
    out = Path(run_dir)
    if not (out / "summary.json").is_file() or not has_checkpoint(out):
        raise InvalidArgumentError(f"run_dir: {out} holds no learning run (summary.json and checkpoint.json)")
    summary = json.loads(read_verified(out / "summary.json"))  # checked against the run's manifest first
    ck = read_checkpoint(out)
    sc = Scenario.from_dict(ck.scenario)
    written = [out / "learning_curve.png"]
    plot_learning_curve(summary["trials"], path=written[0], solved_cost=sc.solved_cost,
                        solved_window_s=sc.solved_window_s)
    if ck.trajectories:
        tr = ck.trajectories[-1]
        # units from the plant: the built-in model named by the scenario, or the FMU's model description
        plot_trajectory(tr.times, tr.states, tr.actions, tr.costs, state_names=sc.state, action_names=sc.action,
                        units=sc.fmu, path=out / "final_trial.png", action_bounds=sc.u_max)
        written.append(out / "final_trial.png")
    if any(t.get("success_rate") is not None for t in summary["trials"]):  # the run judged its policies
        plot_success_rate(summary["trials"], path=out / "success_rate.png", title=f"{sc.name}: success against "
                          "experience")
        written.append(out / "success_rate.png")
    return written
