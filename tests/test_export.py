"""Specifications of pilco_casadi.export: loading, C code and shared library, policy FMU, co-simulation and
the ``export`` command.

The policy is the committed fixture ``tests/data/pendulum_policy.casadi`` (see tests/data/README.md).
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from pilco_casadi import export as ex
from pilco_casadi.cli import main
from pilco_casadi.learning.runs import load_policy
from pilco_casadi.learning.scenarios import get_scenario, is_solved, open_plant
from pilco_casadi.plants.build import fmu_path

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def policy() -> ca.Function:
    return load_policy(DATA / "pendulum_policy.casadi")


@pytest.fixture(scope="module")
def scenario():
    return get_scenario("pendulum")


@pytest.fixture(scope="module")
def states() -> np.ndarray:
    """200 states spread over several turns and fast rates, from a seeded Generator."""
    rng = np.random.default_rng(20261214)
    return np.column_stack([rng.uniform(-2 * np.pi, 3 * np.pi, 200), rng.uniform(-12.0, 12.0, 200)])


@pytest.fixture(scope="module")
def policy_fmu(policy, scenario, tmp_path_factory) -> Path:
    return ex.export_fmu(policy, tmp_path_factory.mktemp("policy_fmu") / "policy.fmu", scenario.state, scenario.action)


def _values(fn, X: np.ndarray) -> np.ndarray:
    return np.array([np.asarray(fn(x), dtype=float).ravel() for x in X])


def test_load_policy_returns_a_column_function_and_rejects_other_files(policy, tmp_path):
    assert policy.size_in(0) == (2, 1) and policy.size_out(0) == (1, 1)
    assert policy.name_in() == ["x"] and policy.name_out() == ["u"]
    bad = tmp_path / "bad.casadi"
    bad.write_text("not a serialised function")
    with pytest.raises(ValueError, match="path: .* is not a serialised casadi.Function"):
        load_policy(bad)
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y", 2)
    two = tmp_path / "two_inputs.casadi"
    ca.Function("f", [x, y], [x + y]).save(str(two))
    with pytest.raises(ValueError, match="path: expected one input"):
        load_policy(two)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.casadi")


def test_compiled_c_library_equals_the_function(policy, states, tmp_path):
    # Same operations in the same order in C (no -ffast-math): equal to 1e-12 (in practice bit-identical).
    c_file = ex.export_c(policy, tmp_path, "policy")
    header = tmp_path / "policy.h"
    assert c_file == tmp_path / "policy.c" and header.is_file()
    source = c_file.read_text()
    assert "int main(" not in source and "mexFunction" not in source
    assert "int policy(const casadi_real** arg" in source
    lib = ex.compile_c(c_file)
    assert lib == tmp_path / "policy.so" and lib.is_file()
    compiled = ca.external("policy", str(lib))
    np.testing.assert_allclose(_values(compiled, states), _values(policy, states), rtol=0, atol=1e-12)


def test_compiled_c_library_called_through_ctypes_equals_the_function(policy, states, tmp_path):
    # The bare C entry point with CasADi's calling convention, without CasADi on the calling side.
    import ctypes

    lib_path = ex.compile_c(ex.export_c(policy, tmp_path, "pendulum_pi"))
    lib = ctypes.CDLL(str(lib_path))
    sz_arg, sz_res, sz_iw, sz_w = (ctypes.c_longlong() for _ in range(4))
    sizes = (ctypes.byref(sz_arg), ctypes.byref(sz_res), ctypes.byref(sz_iw), ctypes.byref(sz_w))
    assert lib.pendulum_pi_work(*sizes) == 0
    w = (ctypes.c_double * max(1, sz_w.value))()
    iw = (ctypes.c_longlong * max(1, sz_iw.value))()
    x_buf, u_buf = (ctypes.c_double * 2)(), (ctypes.c_double * 1)()
    arg = (ctypes.POINTER(ctypes.c_double) * max(1, sz_arg.value))(ctypes.cast(x_buf, ctypes.POINTER(ctypes.c_double)))
    res = (ctypes.POINTER(ctypes.c_double) * max(1, sz_res.value))(ctypes.cast(u_buf, ctypes.POINTER(ctypes.c_double)))
    out = []
    for x in states:
        x_buf[0], x_buf[1] = float(x[0]), float(x[1])
        assert lib.pendulum_pi(arg, res, iw, w, 0) == 0
        out.append([u_buf[0]])
    np.testing.assert_allclose(np.array(out), _values(policy, states), rtol=0, atol=1e-12)


def test_mx_policy_with_two_actions_exports_to_c_and_fmu(tmp_path):
    # An MX Function with a name other than the C symbol, three states and two actions (the double-pendulum
    # shape of the output): C library and FMU both equal the Function to 1e-12.
    rng = np.random.default_rng(7)
    A, c = rng.standard_normal((2, 3)), rng.standard_normal(2)
    x = ca.MX.sym("x", 3)
    fn = ca.Function("learned", [x], [2.0 * ca.tanh(ca.mtimes(ca.DM(A), ca.sin(x)) + ca.DM(c))], ["x"], ["u"])
    X = rng.uniform(-4.0, 4.0, (50, 3))
    lib = ex.compile_c(ex.export_c(fn, tmp_path, "two_action_policy"))
    compiled = ca.external("two_action_policy", str(lib))
    np.testing.assert_allclose(_values(compiled, X), _values(fn, X), rtol=0, atol=1e-12)
    path = ex.export_fmu(fn, tmp_path / "two.fmu", ["a", "b", "c"], ["u1", "u2"], model_name="two_action_policy")
    with ex.PolicyFMU(path, ["a", "b", "c"], ["u1", "u2"]) as fmu:
        np.testing.assert_allclose(_values(fmu, X), _values(fn, X), rtol=0, atol=1e-12)


def test_export_c_rejects_bad_names(policy, tmp_path):
    with pytest.raises(ValueError, match="name: expected a C identifier"):
        ex.export_c(policy, tmp_path, "my-policy")
    with pytest.raises(FileNotFoundError, match="c_file"):
        ex.compile_c(tmp_path / "missing.c")


def test_compile_c_builds_in_place_with_local_headers_and_reports_compiler_errors(tmp_path):
    from pilco_casadi.errors import CompileError

    # a source beside its own header, as export_c writes them; the library replaces an older one atomically
    (tmp_path / "gain.h").write_text("#define GAIN 2.5\n")
    src = tmp_path / "gain.c"
    src.write_text('#include "gain.h"\ndouble gain(double x) { return GAIN * x; }\n')
    out = tmp_path / "lib" / "gain.so"
    out.parent.mkdir()
    out.write_text("an older library")
    assert ex.compile_c(src, out) == out
    import ctypes

    lib = ctypes.CDLL(str(out))
    lib.gain.restype, lib.gain.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.gain(2.0) == 5.0
    assert [p.name for p in out.parent.iterdir()] == ["gain.so"]  # no build folder or temporary file left
    bad = tmp_path / "bad.c"
    bad.write_text("double bad(void) { return missing_symbol; }\n")
    with pytest.raises(CompileError, match="(?s)compiling bad failed .*bad.c:1:.*missing_symbol"):
        ex.compile_c(bad)
    assert not (tmp_path / "bad.so").exists()
    with pytest.raises(FileNotFoundError, match="compiler: 'no-such-cc-xyz' is not on PATH"):
        ex.compile_c(src, compiler="no-such-cc-xyz")


def test_policy_fmu_is_valid_and_equals_the_function(policy, policy_fmu, states):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(policy_fmu)) == []
    md = read_model_description(str(policy_fmu))
    assert md.fmiVersion == "3.0" and md.modelExchange is not None
    causality = {v.name: v.causality for v in md.modelVariables}
    assert causality["theta"] == "input" and causality["dtheta"] == "input" and causality["u"] == "output"
    assert md.numberOfContinuousStates == 0
    with zipfile.ZipFile(policy_fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    assert not any(v.get("name", "").startswith("__") for v in root.find("ModelVariables"))
    # compiled C inside the FMU, evaluated through fmi3SetFloat64 / fmi3GetFloat64: 1e-12
    with ex.PolicyFMU(policy_fmu, ["theta", "dtheta"], ["u"]) as fmu:
        np.testing.assert_allclose(_values(fmu, states), _values(policy, states), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="action_names: 'v' is not an output"):
        ex.PolicyFMU(policy_fmu, ["theta", "dtheta"], ["v"])


def test_export_fmu_rejects_mismatched_names(policy, tmp_path):
    with pytest.raises(ValueError, match="state_names: expected 2 names, got 1"):
        ex.export_fmu(policy, tmp_path / "p.fmu", ["theta"], ["u"])
    with pytest.raises(ValueError, match="path: expected a file name ending in .fmu"):
        ex.export_fmu(policy, tmp_path / "p.zip", ["theta", "dtheta"], ["u"])


def test_cosimulation_swings_up_and_matches_the_plant_rollout(policy, policy_fmu, scenario):
    # Plant FMU and policy FMU stepped together; the reference is FMUPlant.rollout with the Function on the
    # same plant FMU and the same solver settings. The policy outputs agree to 1e-12 and the dynamics are
    # integrated identically, so the states agree to far better than the 1e-8 required.
    plant_fmu = fmu_path("pendulum")
    tr = ex.cosimulate(plant_fmu, policy_fmu, scenario, scenario.steps, scenario.mu0)
    assert tr.failed is None and tr.n_steps == scenario.steps
    assert is_solved(scenario, tr.times, tr.costs), "the fixture policy swings up and holds"
    with open_plant(scenario) as plant:
        ref = plant.rollout(lambda x: np.asarray(policy(x)).ravel(), scenario.mu0, scenario.steps)
    np.testing.assert_allclose(tr.states, ref.states, rtol=0, atol=1e-8)
    np.testing.assert_allclose(tr.actions, ref.actions, rtol=0, atol=1e-8)
    np.testing.assert_allclose(tr.costs, ref.costs, rtol=0, atol=1e-8)


def test_cartpole_cosimulation_swings_up_and_matches_the_plant_rollout(tmp_path):
    # The committed cart-pole policy (tests/data/README.md) through its FMU, on the cart-pole plant FMU;
    # tolerances as for the pendulum.
    sc = get_scenario("cartpole")
    fn = load_policy(DATA / "cartpole_policy.casadi")
    pol_fmu = ex.export_fmu(fn, tmp_path / "cartpole_policy.fmu", sc.state, sc.action)
    tr = ex.cosimulate(fmu_path("cartpole"), pol_fmu, sc, sc.steps, sc.mu0)
    assert tr.failed is None and is_solved(sc, tr.times, tr.costs), "the fixture policy swings up and holds"
    with open_plant(sc) as plant:
        ref = plant.rollout(lambda x: np.asarray(fn(x)).ravel(), sc.mu0, sc.steps)
    np.testing.assert_allclose(tr.states, ref.states, rtol=0, atol=1e-8)
    np.testing.assert_allclose(tr.actions, ref.actions, rtol=0, atol=1e-8)


def test_export_command_writes_c_library_and_fmu(tmp_path, scenario, capsys):
    shutil.copy(DATA / "pendulum_policy.casadi", tmp_path / "policy.casadi")
    (tmp_path / "summary.json").write_text(json.dumps(
        {"scenario": "pendulum", "state_names": scenario.state, "action_names": scenario.action}))
    assert main(["export", str(tmp_path), "--c", "--fmu"]) == 0
    for name in ("policy.c", "policy.h", "policy.so", "policy.fmu"):
        assert (tmp_path / name).is_file(), name
    assert "policy FMU" in capsys.readouterr().out
    assert main(["export", str(tmp_path / "missing")]) == 2


def test_every_public_function_documents_parameters_and_returns():
    for name in ex.__all__:
        obj = getattr(ex, name)
        doc = obj.__doc__ or ""
        assert doc.strip(), name
        if callable(obj) and not isinstance(obj, type):
            assert "Parameters\n    ----------" in doc and "Returns\n    -------" in doc, name


def test_a_hybrid_policy_exports_with_its_switch_and_cosimulates_as_the_function(policy, scenario, tmp_path):
    # The searched policy with the LQR hand-over designed on the plant's own linearisation: the C code in the FMU
    # holds the switch (the region test, the wrapped angle, the clipped gain) and equals the Function to 1e-12 on
    # both sides of the switch; in co-simulation the hand-over takes the pendulum near the top.
    from pilco_casadi.analysis import linearise_plant
    from pilco_casadi.learning import handover as ho

    up = np.array([np.pi, 0.0])
    _, sys_d = linearise_plant(scenario, up, [0.0], scenario.dt)
    h = ho.design_handover(scenario, sys_d.A, sys_d.B)
    hybrid = ho.hybrid_policy(policy, h, scenario)
    rng = np.random.default_rng(5)
    inside = up + rng.normal(0.0, 0.02, (50, 2))
    inside = inside[np.einsum("ti,ij,tj->t", inside - up, h.P, inside - up) <= h.level]
    assert len(inside) > 20
    probe = np.vstack([inside, inside + [2 * np.pi, 0.0], rng.uniform([-7, -12], [10, 12], (50, 2))])
    fmu_file = ex.export_fmu(hybrid, tmp_path / "hybrid.fmu", scenario.state, scenario.action)
    with ex.PolicyFMU(fmu_file, ["theta", "dtheta"], ["u"]) as fmu:
        np.testing.assert_allclose(_values(fmu, probe), _values(hybrid, probe), rtol=0, atol=1e-12)
    np.testing.assert_allclose(_values(hybrid, inside)[:, 0], -(inside - up) @ h.K[0], rtol=1e-12, atol=1e-14)
    tr = ex.cosimulate(fmu_path("pendulum"), fmu_file, scenario, scenario.steps, scenario.mu0)
    assert tr.failed is None and is_solved(scenario, tr.times, tr.costs)
    assert ho.handover_steps(h, scenario, tr.states) >= 10  # the last second and more ran the LQR
