"""What a sweep runs: scenarios x settings x seeds, each run with its scenario, its settings and its folder.

A **setting** is a set of changes to a scenario and to the :class:`~pilco_casadi.learning.settings.LearnSettings`
of a run, by key (``--set key=value``):

- a key of the settings tree, dotted for its branches: ``trials``, ``stop_when_solved``, ``on_plant_failure``,
  ``search.max_iter``, ``search.method``, ``model.max_full_points``, ``stall.trials``, ``starts.n``,
  ``compile.enabled``, ``plant.isolation``, ... (``seed`` is not a setting: the seeds are the sweep's third
  axis; ``client`` neither: a sweep's runs use the sweep's cluster);
- a field of the :class:`~pilco_casadi.learning.scenarios.Scenario`, as ``scenario.KEY`` or, when no setting has
  that name, as ``KEY`` alone: ``centres``, ``b0``, ``random_trials``, ``duration_s``, ... (not
  ``learn_defaults``: with ``SweepSpec.scenario_defaults``, as in the sweep command, a scenario's own defaults of
  the settings change the base settings of its runs, and ``--set`` changes the settings themselves).

A value is read as JSON (``40``, ``-0.5``, ``true``, ``null``, ``[0.1, 0.2]``) or else taken as text
(``search.method=ipopt``); ``True``/``False``/``None`` are accepted too. Several values separated by commas
(outside brackets) make several settings, and several ``--set`` options make their product:
``--set centres=30,50 --set b0=-0.2,-0.5`` gives four settings. A sweep without ``--set`` has one setting, the
defaults (those of ``pilco-casadi learn``).

A run is named ``<scenario>-seed<S>`` for the default setting and ``<scenario>-<label>-seed<S>`` otherwise, the
label being the setting's changes as given (``centres=30,b0=-0.5``) unless a caller names it; its folder is
``DIR/<name>``. The folder is the run's identity: a sweep started again finds its runs there.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.learning.scenarios import Scenario, get_scenario
from pilco_casadi.learning.settings import ROBUST_RATE, LearnSettings

__all__ = ["Setting", "RunSpec", "SweepSpec", "parse_seeds", "parse_settings", "apply_setting", "ROBUST_RATE"]

_NOT_SETTINGS = {"seed": "the seeds are given with --seeds", "client": "a sweep's runs use the sweep's cluster"}


@dataclass(frozen=True)
class Setting:
    """One setting of a sweep.

    Attributes
    ----------
    changes : ((key, value), ...) in the order given (see the module docstring for the keys)
    label : the name of the setting in run names, tables and plots; "" for the defaults
    """

    changes: tuple[tuple[str, Any], ...] = ()
    label: str = ""

    @property
    def name(self) -> str:
        """The label, or ``"default"`` for the defaults (in tables and plots)."""
        return self.label or "default"

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "changes": {k: v for k, v in self.changes}}


@dataclass
class RunSpec:
    """One run of a sweep.

    Attributes
    ----------
    name : the run's name (its folder under the sweep's folder)
    scenario : the scenario with the setting's changes; settings : the run's settings (its seed included)
    setting : the setting's name; seed : the seed
    run_dir : the run folder
    """

    name: str
    scenario: Scenario
    settings: LearnSettings
    setting: str
    seed: int
    run_dir: Path


@dataclass
class SweepSpec:
    """A sweep: every (scenario, setting, seed), in that order.

    Attributes
    ----------
    scenarios : scenario names or TOML files, as given
    seeds : the seeds (non-negative integers, no repeats)
    settings : the settings (at least one; ``Setting()`` is the defaults)
    out : the sweep's folder
    base : settings every run starts from before its setting's changes (default ``LearnSettings()``; the sweep
        command starts from those of ``pilco-casadi learn``, every learned policy judged over ``rollouts``)
    scenario_defaults : whether each scenario's own ``learn_defaults`` change ``base`` for its runs, before the
        setting's changes (False by default; True in the sweep command and ``benchmarks/learning.py``, whose
        runs are those of ``pilco-casadi learn``)
    rollouts : fresh rollouts per evaluated policy (success rate); 0 evaluates nothing
    runs : the runs, built and validated on construction

    Raises
    ------
    InvalidArgumentError
        On an unknown scenario, a bad key or value of a setting, bad seeds or two runs with one folder.
    """

    scenarios: list[str]
    seeds: list[int]
    settings: list[Setting] = field(default_factory=lambda: [Setting()])
    out: Path = Path("runs/sweep")
    base: LearnSettings = field(default_factory=LearnSettings)
    rollouts: int = 20
    scenario_defaults: bool = False
    runs: list[RunSpec] = field(init=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        if not self.scenarios:
            raise InvalidArgumentError("SCENARIO: expected at least one scenario name or .toml file, got none")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or any(
                not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in self.seeds):
            raise InvalidArgumentError(f"--seeds: expected distinct non-negative integers, got {self.seeds!r}")
        if not self.settings:
            raise InvalidArgumentError("settings: expected at least one setting, got none")
        if isinstance(self.rollouts, bool) or not isinstance(self.rollouts, int) or self.rollouts < 0:
            raise InvalidArgumentError(f"--rollouts: expected a non-negative integer, got {self.rollouts!r}")
        if not isinstance(self.scenario_defaults, bool):
            raise InvalidArgumentError(f"scenario_defaults: expected True or False, got {self.scenario_defaults!r}")
        if self.base.client is not None:
            raise InvalidArgumentError("base.client: expected None (a sweep's runs use the sweep's cluster)")
        self.runs = []
        for name in self.scenarios:
            scenario = get_scenario(name)
            base = self.base
            if self.scenario_defaults and scenario.learn_defaults:
                base = base.with_changes(scenario.learn_defaults, where=f"{scenario.name}: learn_defaults.")
            for setting in self.settings:
                sc, st = apply_setting(scenario, base, setting)
                for seed in self.seeds:
                    run = f"{sc.name}-{_folder_part(setting.label)}-seed{seed}" if setting.label else \
                        f"{sc.name}-seed{seed}"
                    self.runs.append(RunSpec(run, sc, dataclasses.replace(st, seed=seed), setting.name, seed,
                                             self.out / run))
        names = [r.name for r in self.runs]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise InvalidArgumentError(f"SCENARIO: two runs would share the folder {twice[0]} (the same scenario "
                                       f"or setting given twice)")

    def to_dict(self) -> dict[str, Any]:
        """The sweep's description as stored in ``sweep.json``."""
        return {"scenarios": list(self.scenarios), "seeds": list(self.seeds),
                "settings": [s.to_dict() for s in self.settings], "rollouts": self.rollouts,
                "base": self.base.to_dict(), "scenario_defaults": self.scenario_defaults}


def _folder_part(label: str) -> str:
    """A label as part of a folder name (no path separators or spaces)."""
    return re.sub(r"[/\\\s]+", "_", label)


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"0-9"``, ``"3"``, ``"0,2,5-7"`` (ranges inclusive), in the order given.

    Raises
    ------
    InvalidArgumentError
        Naming ``--seeds`` and the text.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise InvalidArgumentError(f"--seeds: expected seeds such as 0-9 or 0,2,5-7, got {text!r}")
        first, last = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise InvalidArgumentError(f"--seeds: expected each seed once, got {text!r}")
    return seeds


def _split_values(text: str) -> list[str]:
    """``a,b,[c,d]`` -> ``["a", "b", "[c,d]"]``: commas outside brackets separate values."""
    parts, depth, current = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    parts.append(current)
    return parts


def _value(text: str) -> Any:
    word = text.strip()
    if word in ("True", "False", "None"):
        return {"True": True, "False": False, "None": None}[word]
    try:
        return json.loads(word)
    except ValueError:
        return word


def parse_settings(options: list[str]) -> list[Setting]:
    """The settings of ``--set key=value[,value...]`` options (their product; one default setting for none).

    Raises
    ------
    InvalidArgumentError
        On an option without ``=``, without a key or value, or a key given twice (naming it). Keys and values
        are checked against a scenario by :func:`apply_setting`.
    """
    axes: list[list[tuple[str, Any, str]]] = []
    seen = set()
    for option in options:
        key, sep, values = option.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise InvalidArgumentError(f"--set: expected KEY=VALUE[,VALUE...], got {option!r}")
        if key in seen:
            raise InvalidArgumentError(f"--set {key}: the key is given twice; list its values as {key}=A,B")
        seen.add(key)
        axes.append([(key, _value(v), v.strip()) for v in _split_values(values)])
    if not axes:
        return [Setting()]
    return [Setting(tuple((k, v) for k, v, _ in combo), ",".join(f"{k}={raw}" for k, _, raw in combo))
            for combo in itertools.product(*axes)]


def apply_setting(scenario: Scenario, base: LearnSettings, setting: Setting) -> tuple[Scenario, LearnSettings]:
    """The scenario and settings of a run of ``setting`` (validated).

    Raises
    ------
    InvalidArgumentError
        ``--set KEY=VALUE: ...`` naming an unknown key (with the known ones) or why the value is refused.
    """
    learn: list[tuple[str, Any]] = []
    for key, value in setting.changes:
        if key in _NOT_SETTINGS:
            raise InvalidArgumentError(f"--set {key}: not a setting of a sweep ({_NOT_SETTINGS[key]})")
        path = key.split(".")
        if path[0] == "scenario" or (path[0] not in _fields(LearnSettings) and path[0] in _fields(Scenario)):
            field_name = path[-1] if path[0] == "scenario" else path[0]
            try:
                if len(path) > (2 if path[0] == "scenario" else 1) or field_name not in _fields(Scenario):
                    raise InvalidArgumentError(f"unknown scenario key; known keys are {sorted(_fields(Scenario))}")
                if field_name == "learn_defaults":
                    raise InvalidArgumentError("a scenario's defaults of the settings; give the settings themselves, "
                                               "such as --set starts.n=2")
                scenario = scenario.replace(**{field_name: value})
            except (InvalidArgumentError, TypeError, ValueError) as exc:
                raise InvalidArgumentError(f"--set {key}={json.dumps(value)}: {exc}") from exc
        elif path[0] not in _fields(LearnSettings):
            known = sorted(_fields(LearnSettings) - set(_NOT_SETTINGS))
            raise InvalidArgumentError(f"--set {key}={json.dumps(value)}: unknown key; known keys are {known}; or a "
                                       f"scenario key")
        else:
            learn.append((key, value))
    return scenario, base.with_changes(learn, where="--set ")


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.init}
