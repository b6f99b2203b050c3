# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Pendubot swing-up with exploration
#
# The pendubot of the paper (section IV-A): two thin rods of 0.5 kg and 0.6 m, a torque of at most
# 3.5 Nm on the first joint only, sampled at 13.3 Hz (dt = 0.075 s) over 3 s trials. Both links start
# hanging down; the cost penalises the distance of the outer tip from its upright position with width
# 1/a = 0.5 m, so the cost stays near 1 until the outer tip rises above the horizontal.
#
# The paper adds goal-directed exploration (eq. 5): the policy search minimises
# sum_t E[c_t] + b std[c_t], with b = -0.2 in the first learned trial rising linearly to 0 in the last, so
# early policies are rewarded for predictions whose cost is uncertain in promising regions.
#
# **Settings.** Without `CI` the notebook runs the scenario's settings (100 RBF centres, up to 40 learned
# trials as in the reference implementation, up to 150 optimiser iterations per search) with restarts on a
# stall (`stall=StallSettings(trials=5)`: after 5 learned trials whose predicted costs span at most 0.5, the
# next search starts from a fresh initial policy; not in the paper), judges every learned policy over 20
# fresh rollouts (`evaluation`), hands over to an LQR gain near the top once the model knows the upright
# state (`handover`, section 6), and stops at the first robust policy (success >= 0.9). A long run, not
# timed here; the README's learning figures say what such runs gave on the benchmark's seeds (the paper
# reports a solution after about 90 s of experience, about 30 trials of 3 s). With `CI` set it runs two
# learned trials with 10 centres, 10 optimiser iterations and 2 evaluation rollouts: it exercises the
# workflow, the exploration schedule and the plots, and it cannot swing the pendubot up.

# %%
import json
import os
import time
from pathlib import Path

import numpy as np
from IPython.display import Image, display
from matplotlib.figure import Figure

from pilco_casadi import (
    DynamicsModelSettings,
    EvaluationSettings,
    GPSettings,
    HandoverSettings,
    LearnSettings,
    PolicySearchSettings,
    StallSettings,
    Trajectory,
    exploration_weight,
    fmu_path,
    get_scenario,
    immediate_cost,
    learn,
    plotting,
    success_rate,
)
from pilco_casadi.models import get_model

CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
SEED = 3  # of the benchmark's seeds 0-4 with stall restarts, seeds 1-4 were solved (seed 3 after 63 s)
OUT = Path(os.environ.get("PILCO_NOTEBOOK_OUT", "runs")).resolve() / "02_pendubot"
OUT.mkdir(parents=True, exist_ok=True)
print(f"CI mode: {CI}; outputs in {OUT}")

# %% [markdown]
# ## 1. Scenario and plant

# %%
scenario = get_scenario("pendubot")
if CI:
    scenario = scenario.replace(centres=10)
n_learned = 2 if CI else scenario.trials
settings = LearnSettings(
    seed=SEED, trials=n_learned, search=PolicySearchSettings(max_iter=10 if CI else 150),
    model=DynamicsModelSettings(full=GPSettings(max_iter=100 if CI else 300)), stall=StallSettings(trials=5),
    evaluation=EvaluationSettings(rollouts=2 if CI else 20), handover=HandoverSettings(mode="lqr"),
    stop_when_solved=not CI,
)
print(f"FMU: {fmu_path('pendubot')}")
for key in ("state", "action", "angles", "dt", "duration_s", "u_max", "b0", "centres", "random_trials"):
    print(f"{key:14s} {getattr(scenario, key)}")
print(f"{'steps T':14s} {scenario.steps}")
print(f"{'diag S0':14s} {np.diag(scenario.S0)}")

# %% [markdown]
# The cost as a function of the two link angles (rates zero): near 1 wherever the outer tip is more than
# about one link length from the target, and a narrow well around theta1 = theta2 = pi (both links up).

# %%
grid = np.linspace(-np.pi, 2 * np.pi, 181)
t1, t2 = np.meshgrid(grid, grid)
states = np.column_stack([t1.ravel(), t2.ravel(), np.zeros(t1.size), np.zeros(t1.size)])
c = immediate_cost(scenario, states).reshape(t1.shape)
fig = Figure(figsize=(5.5, 4.5))
ax = fig.add_subplot()
im = ax.contourf(t1, t2, c, levels=np.linspace(0, 1, 11), cmap="viridis")
fig.colorbar(im, ax=ax, label="immediate cost")
ax.plot([np.pi], [np.pi], "rx", ms=10, mew=2, label="target (upright)")
ax.plot([0], [0], "wo", label="start (hanging)")
ax.set_xlabel("theta1 (rad)")
ax.set_ylabel("theta2 (rad)")
ax.legend(loc="lower left", fontsize=8)
fig.savefig(OUT / "cost_landscape.png", dpi=100, bbox_inches="tight")
display(Image(filename=str(OUT / "cost_landscape.png")))

# %% [markdown]
# ## 2. The exploration schedule
#
# b for each learned trial of this run (the learner takes it from `exploration_weight`):

# %%
schedule = [exploration_weight(i, n_learned, scenario.b0) for i in range(n_learned)]
print("b per learned trial:", np.round(schedule, 3) + 0.0)

# %% [markdown]
# ## 3. Learning
#
# Per trial, "lost at" is the time at which the model's prediction loses track of an angle (its predicted
# standard deviation exceeds pi/2; "-" when it tracks both links to the end or nothing was predicted).
# Beyond it the predicted cost tends to 0.864 per step, the cost of links spread over the whole circle,
# below the 1.0 of links hanging down: a run that learns pushes this time later trial by trial, a run that
# stalls repeats it (see the README's pendubot section).

# %%
run_dir = OUT / "run"
t0 = time.perf_counter()
# overwrite=True: running this cell again moves the earlier run aside (to run.old-<time>) instead of
# refusing the folder; resume=True would continue it instead
result = learn(scenario, settings, run_dir, overwrite=True)
print(f"wall time {time.perf_counter() - t0:.1f} s")

# %%
summary = json.loads((run_dir / "summary.json").read_text())
for t in summary["trials"]:
    pred = "      -" if t["predicted_cost"] is None else f"{t['predicted_cost']:7.2f}"
    b = "    -" if t["exploration_b"] is None else f"{t['exploration_b'] + 0.0:5.2f}"  # + 0.0: no "-0.00"
    lost = t.get("predicted_lost_s")
    lost = "    -" if lost is None else f"{lost:5.2f}"
    print(f"trial {t['index']:2d} {t['kind']:8s} b {b}  experience {t['experience_s']:5.1f} s  "
          f"predicted {pred}  lost at {lost} s  actual {t['actual_cost']:6.2f}  solved {t['solved']}")
plotting.plot_learning_curve(summary["trials"], path=OUT / "learning_curve.png", title="pendubot")
display(Image(filename=str(OUT / "learning_curve.png")))

# %% [markdown]
# ## 4. The last learned trial against its prediction (mean +- 2 std)

# %%
last = max(t["index"] for t in summary["trials"] if t["kind"] == "learned")
traj = Trajectory.load(run_dir / f"trial_{last:02d}.npz")
pred = np.load(run_dir / f"prediction_{last:02d}.npz")
Dx, T1 = scenario.Dx, pred["M"].shape[0]
S_pred = pred["S"].reshape(Dx, T1, Dx).transpose(1, 0, 2)  # (T + 1, Dx, Dx) from the stacked blocks
# the symbolic model behind the FMU: its variables give the units of the labels, its geometry draws the scenes
model = get_model(scenario.fmu, **scenario.parameters)
plotting.plot_trajectory(
    traj, predicted_mean=pred["M"], predicted_std=S_pred, action_bounds=scenario.u_max, units=model,
    observed=True, path=OUT / "trajectory.png", title=f"pendubot, trial {last}",
)
display(Image(filename=str(OUT / "trajectory.png")))
std = np.sqrt(np.maximum(np.einsum("tii->ti", S_pred), 0.0))
inside = np.abs(traj.states - pred["M"]) <= 2 * std
for i, name in enumerate(scenario.state):
    print(f"{name:8s}: {inside[1:, i].mean():.0%} of steps 1..T inside the predicted +-2 std band")
cm, cs = pred["cost_mean"][1:], np.sqrt(np.maximum(pred["cost_var"][1:], 0.0))
print(f"immediate cost inside +-2 std at {plotting.calibration_coverage(cm, cs, traj.costs[1:]):.0%} of the steps")

# %% [markdown]
# ## 5. Snapshots (like the paper's Fig. 5) and animation

# %%
plotting.snapshot_strip(model, traj, every=8, actions=traj.actions, costs=traj.costs,
                        action_bounds=scenario.u_max, path=OUT / "snapshots.png")
display(Image(filename=str(OUT / "snapshots.png")))
gif = plotting.animate(model, traj, None, OUT / "last_trial.gif")
display(Image(filename=str(gif)))

# %% [markdown]
# ## 6. Success against experience
#
# The learner judged every learned trial's policy over fresh rollouts from p(x0) (20 without CI, 2 with CI;
# they are not experience and train nothing). Filled markers are policies that ran with the LQR hand-over,
# hollow ones the searched policy alone (the trial's model did not know the goal yet); the run stops at the
# first robust policy (success >= 0.9). Each trial's record says why it had no hand-over, or its gain.

# %%
for t in summary["trials"]:
    if t["kind"] == "learned":
        ho = t["handover"] or {}
        what = (f"LQR on {ho['steps']} steps, gain {np.round(ho['gain'], 2).tolist()}" if ho.get("used")
                else f"no hand-over: {ho.get('reason')}")
        print(f"trial {t['index']:2d}: success {t['success_rate']:.2f}; {what}")
plotting.plot_success_rate(summary["trials"], path=OUT / "success_rate.png", title="pendubot")
display(Image(filename=str(OUT / "success_rate.png")))

# %% [markdown]
# The final policy once more, over fresh rollouts of another Generator than the learner's evaluation:

# %%
evaluation = success_rate(scenario, result.policy, np.random.default_rng(SEED + 1), 2 if CI else 20)
print(f"{evaluation.n_solved} of {evaluation.n_rollouts} fresh rollouts solved ({evaluation.rate:.0%}); "
      f"trial costs {np.round(evaluation.costs, 1)}")
if result.solved:
    print(f"solved after {result.experience_to_solve_s:.1f} s of experience (the paper: about 90 s)")
else:
    print(f"not solved after {result.trials[-1].experience_s:.1f} s of experience"
          + (" (expected with the CI settings)" if CI else ""))

# %% [markdown]
# **What this run shows.** The cost landscape explains why the pendubot needs exploration: the cost is
# flat (about 1) over almost all of the angle plane, so a greedy search sees a gradient only where the
# predicted state distribution already reaches the narrow well. With the full settings the learning
# curve should stay near the maximum cost (40 steps) for many trials and then fall once a trial brings
# the outer tip above the horizontal; the exploration weight is largest in the first trials. It does so
# on 3 of the 5 seeds of the learning benchmark; on the other two the policy keeps both links turning
# over and the curve stays near 33-36 (the README's learning figures, with 40 learned trials, and its hand-over
# section for runs with the hand-over and the robust stop on unseen seeds). The success plot of section 6 shows
# how often each policy succeeded: a solved trial is often a lucky one, and the run stops only at a policy that
# succeeds in at least 18 of 20 fresh rollouts. With the CI
# settings (two learned trials, 10 centres, 10 iterations) the links only swing near the bottom, the
# actual cost stays near 40 and the predicted bands are wide, so the coverage figures printed in section 4
# come out near 100% because the bands span almost everything, not because the model is good. The run
# checks the workflow, the exploration schedule (b = -0.2, then 0) and the plots, not the learning result.
