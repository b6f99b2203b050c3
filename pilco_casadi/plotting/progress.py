"""Learning progress and model calibration: the learning curve, and predicted against incurred costs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from pilco_casadi._util.validation import as_array, as_finite_float, as_positive_float, as_vector
from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.scenarios import SOLVED_COST, SOLVED_WINDOW_S
from pilco_casadi.learning.settings import ROBUST_RATE
from pilco_casadi.plotting._common import attr, check_path, finish, new_figure, times_vector

__all__ = ["TrialSummary", "plot_learning_curve", "plot_success_rate", "calibration_coverage", "plot_cost_calibration"]


@dataclass(frozen=True)
class TrialSummary:
    """One trial of the learning loop, as drawn by :func:`plot_learning_curve`.

    Attributes
    ----------
    duration : float or None
        Seconds of plant interaction in this trial (None when ``experience_s`` is given).
    actual_cost : float
        Sum of the immediate costs observed in the trial.
    predicted_cost : float or None
        Expected sum of immediate costs predicted by the model for the trial's policy (None for random
        trials).
    predicted_cost_std : float or None
        Standard deviation of the predicted sum, if known.
    solved : bool
        Whether the trial met the "solved" criterion.
    random : bool
        Whether the trial applied the initial random policy.
    experience_s : float or None
        Total seconds of plant interaction at the end of this trial, all earlier trials included; when
        None it is the previous total plus ``duration``.
    horizon_steps : int or None
        Steps the trial's policy search predicted (a learner's record); None when not known.
    """

    duration: float | None
    actual_cost: float
    predicted_cost: float | None = None
    predicted_cost_std: float | None = None
    solved: bool = False
    random: bool = False
    experience_s: float | None = None
    horizon_steps: int | None = None


def _solved_from_costs(t: np.ndarray, c: np.ndarray, rule: tuple[float, float]) -> bool:
    """Immediate cost below ``rule[0]`` at every sample of the trial's last ``rule[1]`` seconds,
    [t_end - rule[1], t_end]."""
    threshold, window_s = rule
    if t[-1] - t[0] < window_s:
        return False
    window = t >= t[-1] - window_s - 1e-9 * max(1.0, abs(float(t[-1])))
    return bool(np.all(c[window] < threshold))


def _optional_float(name: str, value: Any) -> float | None:
    return None if value is None else float(as_array(name, value, ()))


def _summarise(i: int, trial: Any, rule: tuple[float, float]) -> TrialSummary:
    """Read one trial (TrialSummary, mapping or object) into a validated TrialSummary; ``rule`` is the
    (threshold, window in s) of the solved rule, applied when the trial does not say."""
    name = f"trials[{i}]"
    duration = attr(trial, "duration")
    experience = attr(trial, "experience_s")
    actual = attr(trial, "actual_cost")
    times = attr(trial, "times")
    costs = attr(trial, "costs")
    solved = attr(trial, "solved")
    rnd = attr(trial, "random")
    if rnd is None:
        rnd = attr(trial, "kind") == "random"
    t = None
    if times is not None:
        t = times_vector(f"{name}.times", times)
        if len(t) < 2:
            raise InvalidArgumentError(f"{name}.times: expected at least 2 samples, got {t.shape}")
        if duration is None:
            duration = float(t[-1] - t[0])
    if duration is None and experience is None:
        raise InvalidArgumentError(f"{name}: expected a duration (s), experience_s or times, got none of them")
    if (actual is None or solved is None) and costs is not None and t is not None:
        c = as_vector(f"{name}.costs", costs)
        if len(c) == len(t):
            # costs of the states after the start, matching the predicted sum over t = 1..T
            tc, cc, summed = t, c, c[1:]
        elif len(c) == len(t) - 1:
            tc, cc, summed = t[1:], c, c
        else:
            raise InvalidArgumentError(f"{name}.costs: expected shape ({len(t)},) or ({len(t) - 1},), got {c.shape}")
        if actual is None:
            actual = float(np.sum(summed))
        if solved is None:
            solved = _solved_from_costs(tc, cc, rule)
    if actual is None:
        raise InvalidArgumentError(f"{name}: expected actual_cost, or times and costs, got neither")
    dur = _optional_float(f"{name}.duration", duration)
    if dur is not None and dur <= 0:
        raise InvalidArgumentError(f"{name}.duration: expected a positive number of seconds, got {dur}")
    pstd = _optional_float(f"{name}.predicted_cost_std", attr(trial, "predicted_cost_std"))
    if pstd is not None and pstd < 0:
        raise InvalidArgumentError(f"{name}.predicted_cost_std: expected a non-negative value, got {pstd}")
    return TrialSummary(
        duration=dur,
        actual_cost=float(as_array(f"{name}.actual_cost", actual, ())),
        predicted_cost=_optional_float(f"{name}.predicted_cost", attr(trial, "predicted_cost")),
        predicted_cost_std=pstd,
        solved=bool(solved),
        random=bool(rnd),
        experience_s=_optional_float(f"{name}.experience_s", experience),
        horizon_steps=None if attr(trial, "horizon_steps") is None else int(attr(trial, "horizon_steps")),
    )


def _experience(rows: Sequence[TrialSummary]) -> np.ndarray:
    """Cumulative experience (s) at the end of each trial; must grow strictly."""
    out = np.empty(len(rows))
    total = 0.0
    for i, r in enumerate(rows):
        if r.experience_s is not None:
            new = r.experience_s
        else:
            assert r.duration is not None  # guaranteed by _summarise
            new = total + r.duration
        if not new > total:
            raise InvalidArgumentError(
                f"trials[{i}].experience_s: expected more than the previous total {total:g} s, got {new:g}"
            )
        out[i] = total = new
    return out


def plot_learning_curve(
    trials: Sequence[Any],
    path: str | Path | None = None,
    *,
    title: str | None = None,
    solved_cost: float = SOLVED_COST,
    solved_window_s: float = SOLVED_WINDOW_S,
) -> Figure:
    """Actual and predicted cost per trial against the total experience at the end of each trial.

    Parameters
    ----------
    trials : sequence of TrialSummary, mappings (e.g. ``dataclasses.asdict`` of the learner's trial
        records) or trajectory-like objects, in order
        Each gives ``experience_s`` (total seconds at the end of the trial), ``duration`` (s) or
        ``times`` (whose span is the duration); ``actual_cost``, or ``times`` and ``costs`` (then the
        actual cost is the sum of the immediate costs of samples 1..N-1, matching a predicted sum over
        t = 1..T); optionally ``predicted_cost``, ``predicted_cost_std``, ``solved``, ``random`` (or
        ``kind == "random"``) and ``horizon_steps``. Without ``solved``, a trial with costs counts as solved when every
        immediate cost in its last ``solved_window_s`` seconds, [t_end - solved_window_s, t_end], is
        below ``solved_cost``.
    path : str or Path, optional
        Where to save (.png, .pdf or .svg).
    title : str, optional
    solved_cost, solved_window_s : float
        The solved rule for trials that do not say whether they were solved; the defaults are those
        of :class:`~pilco_casadi.learning.scenarios.Scenario` (:data:`SOLVED_COST` = 0.1 below,
        :data:`SOLVED_WINDOW_S` = 1 s); pass a scenario's ``solved_cost`` and ``solved_window_s``.

    Returns
    -------
    matplotlib.figure.Figure
        One axes: x = cumulative experience (s), the actual cost per trial (line with markers, random
        trials hollow), the predicted cost (with +-2 std error bars when given), solved trials starred,
        and a dotted vertical line at the experience of the first solved trial. Trials whose
        ``horizon_steps`` is below the longest one of the run (the shorter trials of a horizon curriculum,
        whose costs are sums over fewer steps) are ringed in grey and named in the legend.
    """
    if isinstance(trials, (str, bytes)) or not isinstance(trials, Sequence):
        raise InvalidArgumentError(f"trials: expected a sequence of trials, got {type(trials).__name__}")
    if len(trials) == 0:
        raise InvalidArgumentError("trials: expected at least one trial, got an empty sequence")
    out = check_path(path)
    rule = (as_finite_float("solved_cost", solved_cost), as_positive_float("solved_window_s", solved_window_s))
    rows = [_summarise(i, tr, rule) for i, tr in enumerate(trials)]
    exp = _experience(rows)
    actual = np.array([r.actual_cost for r in rows])
    rnd = np.array([r.random for r in rows])
    solved = np.array([r.solved for r in rows])

    fig = new_figure((7.0, 4.2))
    ax = fig.add_subplot()
    ax.plot(exp, actual, "-", color="C0", lw=1.2, label="actual cost")
    if np.any(~rnd):
        ax.plot(exp[~rnd], actual[~rnd], "o", color="C0", ms=6, label="_learned")
    if np.any(rnd):
        ax.plot(exp[rnd], actual[rnd], "o", mfc="white", mec="C0", ms=6, label="actual cost (random policy)")
    has_pred = np.array([r.predicted_cost is not None for r in rows])
    if np.any(has_pred):
        pe = exp[has_pred]
        pm = np.array([r.predicted_cost for r in rows if r.predicted_cost is not None])
        ps = np.array([r.predicted_cost_std if r.predicted_cost_std is not None else np.nan
                       for r in rows if r.predicted_cost is not None])
        ax.plot(pe, pm, "s--", color="C1", ms=5, lw=1.0, label="predicted cost")
        has_std = np.isfinite(ps)
        if np.any(has_std):
            ax.errorbar(pe[has_std], pm[has_std], yerr=2 * ps[has_std], fmt="none", ecolor="C1", capsize=3,
                        label="predicted ±2 std")
    horizons = np.array([-1 if r.horizon_steps is None else r.horizon_steps for r in rows])
    short = (horizons >= 0) & (horizons < horizons.max())
    if np.any(short):
        ax.plot(exp[short], actual[short], "o", mfc="none", mec="0.5", ms=11, mew=1.2,
                label=f"shorter horizon ({', '.join(str(h) for h in sorted(set(horizons[short])))} of "
                      f"{horizons.max()} steps)")
    if np.any(solved):
        ax.plot(exp[solved], actual[solved], "*", color="C2", ms=14, mec="k", mew=0.6, zorder=5, label="solved")
        first = float(exp[np.argmax(solved)])
        ax.axvline(first, ls=":", color="C2", lw=1.2, label=f"first solved after {first:.1f} s")
    ax.set_xlabel("total experience at the end of the trial (s)")
    ax.set_ylabel("cost of the trial (sum of immediate costs)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or f"learning curve: {len(rows)} trials, {exp[-1]:.1f} s of experience", fontsize="medium")
    return finish(fig, out)


def plot_success_rate(
    trials: Sequence[Any],
    path: str | Path | None = None,
    *,
    title: str | None = None,
    robust_rate: float = ROBUST_RATE,
) -> Figure:
    """Success of every judged policy over its fresh rollouts against the experience that had gone into it.

    Parameters
    ----------
    trials : sequence of the learner's trial records or their mappings (``summary.json``'s ``trials``), in order;
        each gives ``experience_s`` and ``success_rate`` (None for trials not judged: random trials, runs
        without ``LearnSettings.evaluation``), and optionally ``handover`` (the record of the LQR hand-over)
    path : str or Path, optional
        Where to save (.png, .pdf or .svg).
    title : str, optional
    robust_rate : the share of solved rollouts that makes a policy robust (:data:`~pilco_casadi.learning.
        settings.ROBUST_RATE`), drawn as a dashed line

    Returns
    -------
    matplotlib.figure.Figure
        One axes: x = total experience at the end of the trial that ran the policy (s), y = its success rate;
        policies that ran with the LQR hand-over filled, the others hollow, and a dotted vertical line at the
        first robust one.

    Raises
    ------
    InvalidArgumentError
        When no trial has a success rate.
    """
    if isinstance(trials, (str, bytes)) or not isinstance(trials, Sequence):
        raise InvalidArgumentError(f"trials: expected a sequence of trials, got {type(trials).__name__}")
    out = check_path(path)
    robust = as_positive_float("robust_rate", robust_rate)
    judged = [t for t in trials if attr(t, "success_rate") is not None]
    if not judged:
        raise InvalidArgumentError("trials: no trial has a success_rate; judge the policies with "
                                   "LearnSettings.evaluation (pilco-casadi learn --evaluate K)")
    exp = np.array([as_finite_float("experience_s", attr(t, "experience_s")) for t in judged])
    rate = np.array([as_finite_float("success_rate", attr(t, "success_rate")) for t in judged])
    hybrid = np.array([bool((attr(t, "handover") or {}).get("used")) for t in judged])
    fig = new_figure((7.0, 4.2))
    ax = fig.add_subplot()
    ax.plot(exp, rate, "-", color="C0", lw=1.2, label="success over fresh rollouts")
    if np.any(hybrid):
        ax.plot(exp[hybrid], rate[hybrid], "o", color="C0", ms=6, label="with the LQR hand-over")
    if np.any(~hybrid):
        ax.plot(exp[~hybrid], rate[~hybrid], "o", mfc="white", mec="C0", ms=6, label="searched policy alone")
    ax.axhline(robust, ls="--", color="C3", lw=1.0, label=f"robust (>= {robust:g})")
    is_robust = rate >= robust
    if np.any(is_robust):
        first = float(exp[np.argmax(is_robust)])
        ax.axvline(first, ls=":", color="C2", lw=1.2, label=f"first robust after {first:.1f} s")
    ax.set_xlabel("total experience at the end of the trial (s)")
    ax.set_ylabel("share of solved fresh rollouts")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or f"success against experience: {len(judged)} judged policies", fontsize="medium")
    return finish(fig, out)


def calibration_coverage(predicted_mean: Any, predicted_std: Any, actual: Any, k: float = 2.0) -> float:
    """Fraction of steps whose actual cost lies within ``predicted_mean +- k predicted_std``.

    Parameters
    ----------
    predicted_mean : (T,) array
    predicted_std : (T,) array, non-negative
    actual : (T,) array
    k : float
        Half-width of the band in standard deviations.

    Returns
    -------
    float
        The fraction in [0, 1]; about 0.954 for k = 2 when the actual values are Gaussian draws with
        the predicted moments.
    """
    m, s, a = _calibration_inputs(predicted_mean, predicted_std, actual)
    kk = as_positive_float("k", k)
    return float(np.mean(np.abs(a - m) <= kk * s))


def _calibration_inputs(
    predicted_mean: Any, predicted_std: Any, actual: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = as_vector("predicted_mean", predicted_mean)
    if len(m) == 0:
        raise InvalidArgumentError("predicted_mean: expected at least one step, got shape (0,)")
    s = as_vector("predicted_std", predicted_std, len(m))
    if np.any(s < 0):
        raise InvalidArgumentError("predicted_std: expected non-negative standard deviations")
    a = as_vector("actual", actual, len(m))
    return m, s, a


def plot_cost_calibration(
    predicted_mean: Any,
    predicted_std: Any,
    actual: Any,
    path: str | Path | None = None,
    *,
    times: Any = None,
    title: str | None = None,
) -> Figure:
    """Predicted immediate cost (mean +- 2 std) per step against the costs actually incurred.

    Parameters
    ----------
    predicted_mean : (T,) array
        Expected immediate cost per step from moment matching.
    predicted_std : (T,) array
        Standard deviation of the immediate cost per step (from a variance that round-off may leave
        slightly negative, pass ``sqrt(max(var, 0))``).
    actual : (T,) array
        Immediate costs observed in the trial at the same steps.
    path : str or Path, optional
        Where to save (.png, .pdf or .svg).
    times : (T,) array, optional
        Time stamps (s) of the steps; default: the step index.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        One axes with the predicted mean line, its +-2 std band and the actual cost line; the title
        states the fraction of steps inside the band (:func:`calibration_coverage`).
    """
    m, s, a = _calibration_inputs(predicted_mean, predicted_std, actual)
    if times is None:
        t = np.arange(len(m), dtype=float)
        xlabel = "time step"
    else:
        t = times_vector("times", times, len(m))
        xlabel = "time (s)"
    out = check_path(path)
    cover = float(np.mean(np.abs(a - m) <= 2.0 * s))
    fig = new_figure((7.0, 3.8))
    ax = fig.add_subplot()
    ax.fill_between(t, m - 2 * s, m + 2 * s, color="C1", alpha=0.25, lw=0, label="predicted ±2 std")
    ax.plot(t, m, "--", color="C1", lw=1.5, label="predicted mean")
    ax.plot(t, a, "o-", color="C0", ms=3, lw=1.2, label="actual")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("immediate cost")
    ax.set_ylim(min(0.0, float(np.min(m - 2 * s)), float(a.min())) - 0.05, max(1.0, float(a.max())) + 0.05)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or f"cost calibration: {100 * cover:.0f}% of {len(m)} steps inside ±2 std "
                 "(95% expected)", fontsize="medium")
    return finish(fig, out)
