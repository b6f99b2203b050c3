"""Every setting of a learning run is checked on construction: a wrong type, NaN, inf or a value out of range is
refused in one line naming the setting; plain and NumPy numbers are both accepted, booleans never taken for
numbers (issue 18)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.gp import DynamicsModelSettings
from pilco_casadi.gp.fitc import SparseGPSettings
from pilco_casadi.gp.full import GPSettings
from pilco_casadi.learning.search import PolicySearchSettings
from pilco_casadi.learning.settings import LearnSettings, PlantSettings, StallSettings


def refused(make, key):
    with pytest.raises(InvalidArgumentError) as info:
        make()
    message = str(info.value)
    assert message.startswith(f"{key}: ") and "\n" not in message, message


@pytest.mark.parametrize("changes, key", [
    (dict(max_time_s=math.nan), "max_time_s"), (dict(max_time_s=math.inf), "max_time_s"),
    (dict(max_time_s=True), "max_time_s"), (dict(max_time_s="5"), "max_time_s"),
    (dict(max_iter=1.5), "max_iter"), (dict(max_iter=math.nan), "max_iter"), (dict(max_iter=True), "max_iter"),
    (dict(tol=math.nan), "tol"), (dict(tol=-1.0), "tol"), (dict(tol=0.0), "tol"),
    (dict(memory=0), "memory"), (dict(memory=2.5), "memory"),
    (dict(max_restarts=math.nan), "max_restarts"), (dict(max_restarts=-1), "max_restarts"),
    (dict(verbose="no"), "verbose"), (dict(method=["lbfgs"]), "method"),
])
def test_policy_search_settings_refuse_bad_values(changes, key):
    refused(lambda: PolicySearchSettings(**changes), key)


@pytest.mark.parametrize("make, key", [
    (lambda: GPSettings(max_iter=math.nan), "max_iter"), (lambda: GPSettings(max_iter=True), "max_iter"),
    (lambda: GPSettings(snr_max="5"), "snr_max"), (lambda: GPSettings(penalty_power=math.inf), "penalty_power"),
    (lambda: GPSettings(gtol=True), "gtol"), (lambda: GPSettings(blas_threads=math.nan), "blas_threads"),
    (lambda: SparseGPSettings(n_inducing=math.nan), "n_inducing"),
    (lambda: SparseGPSettings(inducing_ridge="0"), "inducing_ridge"),
    (lambda: DynamicsModelSettings(max_full_points=math.nan), "max_full_points"),
    (lambda: StallSettings(tolerance="0.5"), "stall.tolerance"),
    (lambda: PlantSettings(step_timeout_s=math.nan), "plant.step_timeout_s"),
    (lambda: PlantSettings(isolation=["process"]), "plant.isolation"),
    (lambda: LearnSettings(on_plant_failure=["stop"]), "on_plant_failure"),
    (lambda: LearnSettings.from_dict({"search": {"tol": math.nan}}), "tol"),
    (lambda: LearnSettings.from_dict({"model": {"max_full_points": math.nan}}), "max_full_points"),
])
def test_the_settings_tree_refuses_bad_values(make, key):
    refused(make, key)


def test_numpy_numbers_are_settings_too_and_become_plain_values():
    search = PolicySearchSettings(max_iter=np.int64(20), max_time_s=np.float32(5.0), tol=np.float64(1e-8),
                                  memory=np.int32(5), max_restarts=np.int64(0))
    assert (search.max_iter, search.memory, search.max_time_s) == (20, 5, 5.0) and type(search.max_iter) is int
    plant = PlantSettings(step_timeout_s=np.int64(5), trial_timeout_s=np.float32(60.0))
    assert (plant.step_timeout_s, plant.trial_timeout_s) == (5.0, 60.0)
    assert StallSettings(trials=np.int64(3), tolerance=np.int64(1)).tolerance == 1.0
    settings = LearnSettings(seed=np.int64(4), search=search, plant=plant)
    assert LearnSettings.from_dict(settings.to_dict()).to_dict() == settings.to_dict()


def test_settings_change_by_key_in_order_with_the_hand_over_first():
    from pilco_casadi.learning.handover import HandoverSettings

    base = LearnSettings(handover=HandoverSettings(mode="lqr"))
    mpc = base.with_changes([("controller", "mpc"), ("handover.mode", "off")])
    assert (mpc.controller, mpc.handover.mode) == ("mpc", "off")
    # the result is checked, not each step: back from GP-MPC in either order as well
    for changes in ([("controller", "policy"), ("handover.mode", "lqr")], [("handover.mode", "lqr"),
                                                                           ("controller", "policy")]):
        assert mpc.with_changes(changes) == base
    with pytest.raises(InvalidArgumentError, match=r"^handover\.mode: a GP-MPC run") as info:
        base.with_changes({"controller": "mpc"})
    assert getattr(info.value, "key", None) is None  # a combination, not one bad value
    with pytest.raises(InvalidArgumentError, match=r"^trials=-1: trials: expected None or") as info:
        base.with_changes({"trials": -1})
    assert info.value.key == "trials"
    with pytest.raises(InvalidArgumentError, match=r"^starts\.n=\"<object.*: starts\.n: expected a positive"):
        base.with_changes({"starts.n": object()})  # a value JSON cannot write is named all the same
    with pytest.raises(InvalidArgumentError, match=r"^trials\.n=2: unknown key; trials is a value, not a branch"):
        base.with_changes({"trials.n": 2})
    with pytest.raises(InvalidArgumentError, match=r"^changes: expected a mapping of settings keys"):
        base.with_changes("starts.n=2")  # type: ignore[arg-type]
    assert base.with_changes({"starts.n": 2, "search.max_iter": 40}).to_dict() == LearnSettings.from_dict(
        {**base.to_dict(), "starts": {"n": 2, "perturbation": 0.1},
         "search": {**base.to_dict()["search"], "max_iter": 40}}).to_dict()
    assert base.controller == "policy" and base.starts.n == 1  # a copy; the original is untouched
    assert base.with_changes({}) == base and base.with_changes({}) is not base
    with pytest.raises(InvalidArgumentError, match=r"^client=\"tcp://a:1\": unknown key; known keys are"):
        base.with_changes({"client": "tcp://a:1"})
    with pytest.raises(InvalidArgumentError, match=r"^--set starts\.m=2: unknown key of StartSettings"):
        base.with_changes({"starts.m": 2}, where="--set ")
