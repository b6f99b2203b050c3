"""Specifications of the notebooks: each jupytext percent file in ``notebooks/`` runs top to bottom.

Each notebook is converted with jupytext and executed by nbclient in a fresh ``python3`` kernel with
``CI=true`` in the environment (the notebooks then shrink their loops: fewer trials, centres and
iterations) and ``PILCO_NOTEBOOK_OUT`` pointing at a temporary folder, which receives every file a
notebook writes. A notebook fails its test when any cell raises, when it runs longer than its budget,
or when it does not write the figures it promises.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext", reason="the test extra installs jupytext")
nbclient = pytest.importorskip("nbclient", reason="the test extra installs nbclient")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"

# Wall-time budget of one notebook with CI set. Measured on the shared 2-core machine under a load average
# of about 6: cart-pole 31-39 s, pendubot 30-32 s, third-party FMU 45 s, analysis and export 31-38 s. The
# budget leaves a factor of 5 over the slowest for a busier machine while still catching a notebook whose
# CI settings were forgotten (the full settings run for an hour or more).
BUDGET_S = 240.0

# The figures (relative to PILCO_NOTEBOOK_OUT) each notebook must write: a notebook that ran but drew
# nothing, or skipped its plots, fails here.
EXPECTED = {
    "01_cartpole_swing_up.py": [
        "01_cartpole_swing_up/learning_curve.png",
        "01_cartpole_swing_up/trajectory.png",
        "01_cartpole_swing_up/cost_calibration.png",
        "01_cartpole_swing_up/snapshots.png",
        "01_cartpole_swing_up/last_trial.gif",
        "01_cartpole_swing_up/run/policy.casadi",
    ],
    "02_pendubot.py": [
        "02_pendubot/cost_landscape.png",
        "02_pendubot/learning_curve.png",
        "02_pendubot/success_rate.png",
        "02_pendubot/trajectory.png",
        "02_pendubot/snapshots.png",
        "02_pendubot/last_trial.gif",
        "02_pendubot/run/policy.casadi",
    ],
    "03_bring_your_own_fmu.py": [
        "03_bring_your_own_fmu/fmus/pendulum_me.fmu",
        "03_bring_your_own_fmu/fmus/PendulumSlave.fmu",
        "03_bring_your_own_fmu/thirdparty_pendulum.toml",
        "03_bring_your_own_fmu/plant_check.png",
        "03_bring_your_own_fmu/learning_curve.png",
        "03_bring_your_own_fmu/trajectory.png",
        "03_bring_your_own_fmu/snapshots.png",
        "03_bring_your_own_fmu/last_trial.gif",
        "03_bring_your_own_fmu/policy_on_cosimulation_fmu.png",
    ],
    "04_analysis_and_export.py": [
        "04_analysis_and_export/poles.png",
        "04_analysis_and_export/linear_vs_nonlinear.png",
        "04_analysis_and_export/c/pendulum_policy.c",
        "04_analysis_and_export/c/pendulum_policy.h",
        "04_analysis_and_export/c/pendulum_policy.so",
        "04_analysis_and_export/pendulum_policy.fmu",
        "04_analysis_and_export/cosimulation.png",
    ],
}


def notebook_files() -> list[str]:
    return sorted(p.name for p in NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def test_every_notebook_has_its_expected_outputs_listed():
    assert notebook_files() == sorted(EXPECTED)


@pytest.mark.parametrize("name", notebook_files())
def test_notebook_is_a_percent_script_with_text_and_ci_settings(name):
    text = (NOTEBOOKS / name).read_text()
    assert "format_name: percent" in text.split("# %%", 1)[0], "jupytext header missing"
    nb = jupytext.reads(text, fmt="py:percent")
    assert any(c.cell_type == "code" for c in nb.cells)
    assert any(c.cell_type == "markdown" for c in nb.cells)
    # the loops must shrink under CI: every notebook reads the variable
    assert 'os.environ.get("CI"' in text


def test_no_notebook_with_outputs_is_committed():
    # the percent .py files are the only committed form; an .ipynb (which carries outputs) must not creep in
    import shutil
    import subprocess

    git = shutil.which("git")
    repo = NOTEBOOKS.parent
    if git is None or not (repo / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run([git, "ls-files", "notebooks"], cwd=repo, capture_output=True, text=True, check=True)
    names = tracked.stdout.split()
    assert names and not [n for n in names if n.endswith(".ipynb")]


def test_python3_kernel_is_installed():
    from jupyter_client.kernelspec import KernelSpecManager

    spec = KernelSpecManager().get_kernel_spec("python3")
    assert spec.language == "python"


@pytest.mark.slow
@pytest.mark.parametrize("name", notebook_files())
def test_notebook_runs_top_to_bottom_with_ci_settings(name, tmp_path, monkeypatch):
    monkeypatch.setenv("CI", "true")
    monkeypatch.setenv("PILCO_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = jupytext.read(NOTEBOOKS / name, fmt="py:percent")
    client = nbclient.NotebookClient(
        nb, timeout=int(BUDGET_S), kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    t0 = time.perf_counter()
    client.execute()
    wall = time.perf_counter() - t0
    print(f"{name}: {wall:.1f} s")
    assert wall < BUDGET_S, f"{name} took {wall:.0f} s with CI set (budget {BUDGET_S:.0f} s)"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    for rel in EXPECTED[name]:
        path = tmp_path / rel
        assert path.is_file() and path.stat().st_size > 0, f"{name} did not write {rel}"
    figures = os.environ.get("PILCO_NOTEBOOK_FIGURES")
    if figures:  # keep the files and the executed notebook (with outputs) for a human look
        import shutil

        import nbformat

        dest = Path(figures) / Path(name).stem
        shutil.copytree(tmp_path, dest, dirs_exist_ok=True)
        nbformat.write(nb, dest / (Path(name).stem + ".ipynb"))


@pytest.mark.slow
def test_notebook_03_builds_its_fmus_in_a_copy_without_the_tests(tmp_path, monkeypatch):
    # A user copies the notebook with its thirdparty folder somewhere else: the cells up to the FMU build
    # must run there, with no tests/ folder in reach.
    import shutil

    name = "03_bring_your_own_fmu.py"
    copy = tmp_path / "copy"
    shutil.copytree(NOTEBOOKS / "thirdparty", copy / "thirdparty")
    shutil.copy(NOTEBOOKS / name, copy / name)
    assert not any((p / "tests").exists() for p in (copy, *copy.parents))
    monkeypatch.setenv("CI", "true")
    monkeypatch.setenv("PILCO_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = jupytext.read(copy / name, fmt="py:percent")
    build = next(i for i, c in enumerate(nb.cells) if c.cell_type == "code" and "build_pendulum_cs" in c.source)
    nb.cells = nb.cells[: build + 1]
    client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                     resources={"metadata": {"path": str(copy)}})
    client.execute()
    for fmu in ("pendulum_me.fmu", "PendulumSlave.fmu"):
        path = tmp_path / "out" / "03_bring_your_own_fmu" / "fmus" / fmu
        assert path.is_file() and path.stat().st_size > 0
