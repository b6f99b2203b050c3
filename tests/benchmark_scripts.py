"""The scripts of ``benchmarks/`` as modules, for the tests that run them on small finished runs."""

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str, monkeypatch: pytest.MonkeyPatch, results: Path) -> ModuleType:
    """``benchmarks/<name>.py`` loaded as a module (its folder on ``sys.path``, for ``_results``), writing its
    results under ``results`` instead of ``benchmarks/results``."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(f"{name}_benchmark", BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "RESULTS", results)
    return module
