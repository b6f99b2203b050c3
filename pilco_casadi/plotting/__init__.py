"""Pictures of trajectories, plant scenes, learning progress, model calibration and closed-loop poles.

Every function takes plain arrays (or a trajectory-like object with attributes ``times``, ``states``,
``actions``, ``costs`` and optionally ``state_names`` / ``action_names``), draws with matplotlib's object
interface on the Agg canvas (``pyplot`` is never imported, nothing is shown) and returns the
:class:`matplotlib.figure.Figure`. When ``path`` is given the figure is also written there; the format
follows the suffix (``.png``, ``.pdf`` or ``.svg``).

Plant facts are not kept here: scenes are drawn from a model's geometry (:mod:`pilco_casadi.models`), units
come from the model's variables, an FMU's model description or the caller (:func:`variable_units`), and
the solved rule of the learning curve defaults to that of :class:`pilco_casadi.learning.scenarios.Scenario`.

Modules by topic:

- :mod:`~pilco_casadi.plotting.trajectories`: :func:`plot_trajectory`;
- :mod:`~pilco_casadi.plotting.scenes`: :func:`snapshot_strip`, :func:`animate`;
- :mod:`~pilco_casadi.plotting.progress`: :func:`plot_learning_curve` (with :class:`TrialSummary`),
  :func:`plot_cost_calibration`, :func:`calibration_coverage`;
- :mod:`~pilco_casadi.plotting.poles`: :func:`plot_poles`;
- :mod:`~pilco_casadi.plotting.units`: :func:`variable_units`;
- :mod:`~pilco_casadi.plotting.run`: :func:`plot_run`, the pictures of a learning run folder.
"""

from __future__ import annotations

from pilco_casadi.plotting.poles import (  # noqa: F401
    plot_poles,
)
from pilco_casadi.plotting.progress import (  # noqa: F401
    TrialSummary,
    calibration_coverage,
    plot_cost_calibration,
    plot_learning_curve,
    plot_success_rate,
)
from pilco_casadi.plotting.run import (  # noqa: F401
    plot_run,
)
from pilco_casadi.plotting.scenes import (  # noqa: F401
    animate,
    snapshot_strip,
)
from pilco_casadi.plotting.trajectories import (  # noqa: F401
    plot_trajectory,
)
from pilco_casadi.plotting.units import (  # noqa: F401
    UnitSource,
    variable_units,
)

__all__ = [
    "plot_trajectory",
    "snapshot_strip",
    "animate",
    "TrialSummary",
    "plot_learning_curve",
    "plot_success_rate",
    "calibration_coverage",
    "plot_cost_calibration",
    "plot_poles",
    "variable_units",
    "UnitSource",
    "plot_run",
]
