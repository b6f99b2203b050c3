"""The LQR hand-over: the learned model's linearisation at the goal, the gain and its switch region, the hybrid
policy as one CasADi Function, and the learner running it."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

from pilco_casadi.errors import InvalidArgumentError
from pilco_casadi.gp import GPModel, SparseGPModel, SparseGPSettings
from pilco_casadi.learning import LearnSettings, learn, training_data, trial_policy
from pilco_casadi.learning import handover as ho
from pilco_casadi.learning.objective import horizon_structure
from pilco_casadi.learning.scenarios import augment_states, get_scenario, open_plant
from pilco_casadi.learning.search import PolicySearchSettings
from pilco_casadi.moments.horizon import controller_function

UPRIGHT = np.array([np.pi, 0.0])


def _trials(sc, starts, rng, steps=15):
    """Trials of uniformly random actions from the given start states, on the pendulum's FMU."""
    with open_plant(sc) as plant:
        return [plant.rollout(rng.uniform(-sc.u_max, sc.u_max, (steps, sc.U)), x0, steps, noise_std=sc.noise_std,
                              rng=rng) for x0 in starts]


@pytest.fixture(scope="module")
def pendulum():
    return get_scenario("pendulum")


@pytest.fixture(scope="module")
def near_top(pendulum):
    """A full GP of the pendulum trained on 8 random-action trials of 1.5 s started near the upright."""
    rng = np.random.default_rng(0)
    starts = [UPRIGHT + rng.normal(0.0, [0.15, 0.3]) for _ in range(8)]
    X, Y = training_data(pendulum, _trials(pendulum, starts, rng))
    return GPModel().fit(X, Y)


def _gp_mean_next(sc, gp, x, u):
    xa = augment_states(np.atleast_2d(x), sc.angles)[:, sc.gp_inputs]
    mean, _ = gp.predict(np.hstack([xa, np.atleast_2d(u)]))
    return np.asarray(x) + mean[0]


@pytest.mark.parametrize("sparse", [False, True])
def test_the_linearisation_is_the_derivative_of_the_models_mean_step(pendulum, near_top, sparse):
    gp = near_top
    if sparse:
        X, Y = gp.X_, gp.Y_
        gp = SparseGPModel(SparseGPSettings(n_inducing=30, max_iter=30)).fit(X, Y, gp.log_hyp_)
    x0, u0 = UPRIGHT + [0.05, -0.1], np.array([0.3])
    A, B = ho.gp_linearisation(pendulum, gp, x0, u0)
    # The mean k(z, X) beta of a GP with length-scales far beyond its data's spread is a sum of large terms that
    # cancel: two exact implementations of it (the model's own predict and the CasADi step) differ by `noise`
    # (~1e-11 here), so a central difference of step h carries up to ~noise / h of rounding; its truncation,
    # ~h^2 |f'''|, is below 1e-9 at h = 1e-4 on this smooth kernel.
    step = ho._mean_step(pendulum, gp)
    noise = max(np.max(np.abs(np.asarray(step(x, u0)).ravel() - _gp_mean_next(pendulum, gp, x, u0)))
                for x in (x0, x0 + [0.1, 0.0], x0 - [0.0, 0.2]))
    h = 1e-4
    tol = 4 * noise / h + 1e-9
    assert tol < 1e-5  # the check still resolves the derivative to 5 digits
    fd_A = np.column_stack([(_gp_mean_next(pendulum, gp, x0 + h * e, u0) - _gp_mean_next(pendulum, gp, x0 - h * e, u0))
                            / (2 * h) for e in np.eye(2)])
    fd_B = ((_gp_mean_next(pendulum, gp, x0, u0 + h) - _gp_mean_next(pendulum, gp, x0, u0 - h)) / (2 * h))[:, None]
    np.testing.assert_allclose(A, fd_A, rtol=0, atol=tol)
    np.testing.assert_allclose(B, fd_B, rtol=0, atol=tol)


def test_the_linearisation_near_data_is_close_to_the_plants(pendulum, near_top):
    from pilco_casadi.analysis import linearise_plant

    _, sys_d = linearise_plant(pendulum, UPRIGHT, [0.0], pendulum.dt)
    A, B = ho.gp_linearisation(pendulum, near_top, UPRIGHT, [0.0])
    # learned from 120 noisy transitions, the one-step map is an estimate: measured 0.17 % (A) and 0.41 % (B) of
    # the largest entry off; 2 % leaves room for other draws and still catches a wrong sign or a missing term
    # (the smallest entry that matters, B's first, is 5 % of the largest)
    assert np.max(np.abs(A - sys_d.A)) <= 0.02 * np.max(np.abs(sys_d.A))
    assert np.max(np.abs(B - sys_d.B)) <= 0.02 * np.max(np.abs(sys_d.B))


def test_the_switch_region_is_the_largest_level_set_where_the_lqr_action_stays_within_the_bounds(pendulum, near_top):
    settings = ho.HandoverSettings(mode="lqr", region=1.0)
    h = ho.lqr_handover(pendulum, near_top, settings)
    assert isinstance(h, ho.Handover)
    K, P, c = h.K, h.P, h.level
    # the maximiser of |K dx| on the boundary dx^T P dx = c reaches the bound exactly ...
    d_star = np.linalg.solve(P, K.T)[:, 0]
    d_star *= np.sqrt(c / (d_star @ P @ d_star))
    assert abs(K @ d_star)[0] == pytest.approx(pendulum.u_max[0], rel=1e-12)
    # ... and no other boundary point exceeds it
    rng = np.random.default_rng(1)
    L = np.linalg.cholesky(P)
    z = rng.normal(size=(2, 2000))
    boundary = np.linalg.solve(L.T, z / np.linalg.norm(z, axis=0)) * np.sqrt(c)
    assert np.max(np.abs(K @ boundary)) <= pendulum.u_max[0] * (1 + 1e-12)
    # V = dx^T P dx decreases along the linear closed loop, so the set is invariant on the model
    Acl = h.A - h.B @ K
    v_now = np.einsum("it,ij,jt->t", boundary, P, boundary)
    v_next = np.einsum("it,ij,jt->t", Acl @ boundary, P, Acl @ boundary)
    assert np.all(v_next < v_now)
    half = ho.lqr_handover(pendulum, near_top, ho.HandoverSettings(mode="lqr", region=0.5))
    assert half.level == pytest.approx(0.5 * c, rel=1e-12)
    assert h.summary()["closed_loop_radius"] < 1.0


def test_no_hand_over_is_built_while_the_model_has_no_data_near_the_goal(pendulum):
    rng = np.random.default_rng(2)
    X, Y = training_data(pendulum, _trials(pendulum, [rng.normal(0.0, [0.2, 0.3]) for _ in range(4)], rng))
    reason = ho.lqr_handover(pendulum, GPModel().fit(X, Y), ho.HandoverSettings(mode="lqr"))
    assert isinstance(reason, str) and "does not know the goal" in reason


def _zero_policy(sc):
    x = ca.SX.sym("x", sc.Dx)
    return ca.Function("policy", [x], [ca.DM.zeros(sc.U)], ["x"], ["u"])


def _swing_policy(sc):
    x = ca.SX.sym("x", sc.Dx)
    return ca.Function("policy", [x], [ca.DM(sc.u_max) * ca.tanh(x[1] + 0.3)], ["x"], ["u"])


def test_the_hybrid_policy_is_the_clipped_lqr_inside_its_region_and_the_searched_policy_outside(pendulum, near_top):
    h = ho.lqr_handover(pendulum, near_top, ho.HandoverSettings(mode="lqr"))
    searched = _swing_policy(pendulum)
    hybrid = ho.hybrid_policy(searched, h, pendulum)
    assert hybrid.name_in() == ["x"] and hybrid.name_out() == ["u"]
    dx = np.array([0.02, -0.05])
    assert dx @ h.P @ dx <= h.level
    np.testing.assert_allclose(np.asarray(hybrid(UPRIGHT + dx)).ravel(), -h.K @ dx, rtol=1e-13, atol=1e-15)
    # the angle is wrapped: a full turn more is the same state
    np.testing.assert_allclose(np.asarray(hybrid(UPRIGHT + dx + [2 * np.pi, 0.0])).ravel(), -h.K @ dx, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(hybrid(UPRIGHT + dx - [2 * np.pi, 0.0])).ravel(), -h.K @ dx, rtol=1e-12)
    for x in ([0.0, 0.0], [1.0, 2.0], UPRIGHT + [0.0, 3.0]):
        assert float((np.asarray(x) - UPRIGHT) @ h.P @ (np.asarray(x) - UPRIGHT)) > h.level
        assert float(hybrid(x)) == float(searched(x))
    # one Function: it survives serialisation with the switch inside
    again = ca.Function.deserialize(hybrid.serialize())
    for x in (UPRIGHT + dx, [1.0, 2.0]):
        assert float(again(x)) == float(hybrid(x))
    # the steps that ran the LQR are the observed states inside the region
    observed = np.array([UPRIGHT + dx, [1.0, 2.0], UPRIGHT - dx, UPRIGHT])
    assert ho.handover_steps(h, pendulum, observed) == 2  # the last state is not followed by an action


def test_the_hybrid_holds_the_pendulum_upright_from_where_the_searched_policy_lets_it_fall(pendulum, near_top):
    h = ho.lqr_handover(pendulum, near_top, ho.HandoverSettings(mode="lqr"))
    searched = _zero_policy(pendulum)
    hybrid = ho.hybrid_policy(searched, h, pendulum)
    x0 = UPRIGHT + [0.1, 0.0]
    assert (x0 - UPRIGHT) @ h.P @ (x0 - UPRIGHT) <= h.level
    rng = np.random.default_rng(3)
    with open_plant(pendulum) as plant:
        held = plant.rollout(lambda x: np.asarray(hybrid(x)).ravel(), x0, 40, noise_std=pendulum.noise_std, rng=rng)
        fell = plant.rollout(lambda x: np.asarray(searched(x)).ravel(), x0, 40, noise_std=pendulum.noise_std, rng=rng)
    assert np.max(np.abs(held.states[-10:, 0] - np.pi)) < 0.02
    assert np.max(np.abs(held.actions)) <= pendulum.u_max[0]
    assert np.max(np.abs(fell.states[:, 0] - np.pi)) > 1.0


def test_hand_over_settings_are_checked():
    with pytest.raises(InvalidArgumentError, match="handover.mode"):
        ho.HandoverSettings(mode="pid")
    for bad in (0.0, 1.5, float("nan"), True):
        with pytest.raises(InvalidArgumentError, match="handover.region"):
            ho.HandoverSettings(region=bad)
    with pytest.raises(InvalidArgumentError, match="handover.lqr_R"):
        ho.HandoverSettings(lqr_R=-1.0)
    with pytest.raises(InvalidArgumentError, match="GP-MPC"):
        LearnSettings(controller="mpc", handover=ho.HandoverSettings(mode="lqr"))
    # a checkpoint written before the hand-over existed reads as off; the setting round-trips
    old = LearnSettings().to_dict()
    del old["handover"]
    assert LearnSettings.from_dict(old).handover.mode == "off"
    st = LearnSettings(handover=ho.HandoverSettings(mode="lqr", region=0.3))
    assert LearnSettings.from_dict(st.to_dict()) == st


@pytest.mark.slow
def test_a_run_with_the_hand_over_executes_saves_and_keeps_the_hybrid(tmp_path):
    sc = get_scenario("pendulum").replace(centres=20)
    settings = LearnSettings(seed=3, trials=4, search=PolicySearchSettings(max_iter=40),
                             handover=ho.HandoverSettings(mode="lqr"))
    result = learn(sc, settings, tmp_path, log=None)
    learned = [t for t in result.trials if t.kind == "learned"]
    # the first learned trial's model has seen only the random trial, hanging: no hand-over; it swings up, and
    # every later trial runs the hybrid and spends its last steps on the LQR
    assert not learned[0].handover["used"] and "does not know the goal" in learned[0].handover["reason"]
    assert all(t.handover["used"] and t.handover["steps"] > 0 and t.solved for t in learned[1:])
    assert all(t.handover["closed_loop_radius"] < 1 for t in learned[1:])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [t["handover"] for t in summary["trials"][1:]] == [t.handover for t in learned]
    saved = ca.Function.load(str(tmp_path / "policy.casadi"))
    K = np.array(learned[-1].handover["gain"])  # the saved policy is the last hybrid: near the goal, its LQR gain
    dx = np.array([0.01, 0.0])
    np.testing.assert_allclose(np.asarray(saved(UPRIGHT + dx)).ravel(), -K @ dx, rtol=1e-10)
    # a finished run resumed keeps its hybrid (it cannot be rebuilt from the policy parameters alone)
    bytes_before = (tmp_path / "policy.casadi").read_bytes()
    again = learn(sc, settings, tmp_path, log=None, resume=True)  # nothing left to run
    assert (tmp_path / "policy.casadi").read_bytes() == bytes_before
    x = np.array([3.0, 0.5])
    assert float(again.policy(x)) == float(saved(x))
    # each trial's executed policy rebuilt from the folder: the last is policy.casadi, an earlier one its own hybrid,
    # the first (no hand-over) its searched policy alone
    for state in (x, UPRIGHT + dx, np.array([-1.0, 2.0])):
        assert float(trial_policy(tmp_path, learned[-1].index)(state)) == float(saved(state))
    K1 = np.array(learned[1].handover["gain"])
    np.testing.assert_allclose(np.asarray(trial_policy(tmp_path, learned[1].index)(UPRIGHT + dx)).ravel(), -K1 @ dx,
                               rtol=1e-10)
    first = np.load(tmp_path / f"prediction_{learned[0].index:02d}.npz")["theta"]
    searched = controller_function(horizon_structure(sc, 1), first, sc.u_max)
    assert float(trial_policy(tmp_path, learned[0].index)(UPRIGHT + dx)) == float(searched(UPRIGHT + dx))


def test_the_commands_hand_over_and_restart_a_stuck_search_by_default_except_under_gp_mpc(tmp_path):
    from pilco_casadi.cli import HANDOVER, STALL_MODE, STALL_TRIALS, _learn_settings, build_parser, learn_defaults
    from pilco_casadi.sweep import parse_settings
    from pilco_casadi.sweep.spec import apply_setting

    def settings(*options):
        return _learn_settings(build_parser().parse_args(["learn", "pendulum", *options]))[1]

    default = settings()
    assert (default.handover.mode, default.stall.trials) == (HANDOVER, STALL_TRIALS) == ("lqr", 3)
    assert default.stall.mode == STALL_MODE == "compete"
    assert settings("--stall-mode", "restart").stall.mode == "restart"
    paper = settings("--handover", "off", "--stall-trials", "0")
    assert (paper.handover.mode, paper.stall.trials) == ("off", 0)
    assert settings("--controller", "mpc").handover.mode == "off"  # GP-MPC has no searched policy
    with pytest.raises(InvalidArgumentError, match="GP-MPC"):
        settings("--controller", "mpc", "--handover", "lqr")
    # the sweep's runs (and benchmarks/learning.py's) start from the learn command's settings, seed and stop rule
    # aside; a GP-MPC setting turns the hand-over off in either order
    assert learn_defaults() == dataclasses.replace(default, seed=0, stop_when_solved=False)
    assert learn_defaults(5).evaluation.rollouts == 5
    base = LearnSettings(handover=ho.HandoverSettings(mode=HANDOVER))
    sc = get_scenario("pendulum")
    for options in (["controller=mpc", "handover.mode=off"], ["handover.mode=off", "controller=mpc"]):
        (setting,) = parse_settings([o for o in options])
        assert apply_setting(sc, base, setting)[1].controller == "mpc"
    with pytest.raises(InvalidArgumentError, match="handover.mode=off"):
        apply_setting(sc, base, parse_settings(["controller=mpc"])[0])


def _untrained_gp(sc, n, rng):
    """A GP conditioned on random inputs and outputs with fixed hyperparameters (no training needed)."""
    D = len(sc.gp_inputs) + sc.U
    X, Y = rng.normal(size=(n, D)), 0.1 * rng.normal(size=(n, sc.Dx))
    log_hyp = np.column_stack([np.log(rng.uniform(0.8, 2.0, size=(sc.Dx, D))), np.full(sc.Dx, np.log(0.5)),
                               np.full(sc.Dx, np.log(0.05))])
    return GPModel().set_hyperparameters(X, Y, log_hyp)


@pytest.mark.parametrize("name", ["cartpole", "double-pendulum"])
def test_the_mean_step_and_its_linearisation_follow_each_scenarios_inputs(name):
    # the cart-pole's GP skips the raw angle (gp_inputs), the double pendulum has two angles and two actions
    sc = get_scenario(name)
    gp = _untrained_gp(sc, 30, np.random.default_rng(4))
    step = ho._mean_step(sc, gp)
    rng = np.random.default_rng(5)
    x, u = rng.normal(size=sc.Dx), rng.normal(size=sc.U)
    np.testing.assert_allclose(np.asarray(step(x, u)).ravel(), _gp_mean_next(sc, gp, x, u), rtol=0, atol=1e-13)
    A, B = ho.gp_linearisation(sc, gp, x, u)
    h = 1e-6  # well-conditioned GP (length-scales ~ data spread): rounding ~1e-16 / h, truncation ~h^2
    fd_A = np.column_stack([(_gp_mean_next(sc, gp, x + h * e, u) - _gp_mean_next(sc, gp, x - h * e, u)) / (2 * h)
                            for e in np.eye(sc.Dx)])
    fd_B = np.column_stack([(_gp_mean_next(sc, gp, x, u + h * e) - _gp_mean_next(sc, gp, x, u - h * e)) / (2 * h)
                            for e in np.eye(sc.U)])
    np.testing.assert_allclose(A, fd_A, rtol=0, atol=1e-8)
    np.testing.assert_allclose(B, fd_B, rtol=0, atol=1e-8)
    hybrid = ho.hybrid_policy(_zero_policy(sc), ho.design_handover(sc, np.eye(sc.Dx) + 0.1 * A, B), sc)
    assert hybrid.size_in(0) == (sc.Dx, 1) and hybrid.size_out(0) == (sc.U, 1)


def test_no_hand_over_when_the_action_has_no_effect_or_the_target_names_no_state(pendulum, near_top):
    reason = ho.design_handover(pendulum, 0.9 * np.eye(2), np.zeros((2, 1)))
    assert isinstance(reason, str) and "no effect" in reason
    odd = pendulum.replace(cost_target=[0.0, 0.0, 0.0, -1.0])  # the sin/cos entries say upright, the angle 0
    reason = ho.lqr_handover(odd, near_top, ho.HandoverSettings(mode="lqr"))
    assert isinstance(reason, str) and "disagrees with its sin/cos entries" in reason


class _InterruptAt:
    """A log stream that raises KeyboardInterrupt (as Ctrl-C would) when the learner reports a given line."""

    def __init__(self, text):
        self.text = text

    def write(self, line):
        if self.text in line:
            raise KeyboardInterrupt
        return len(line)

    def flush(self):
        pass


@pytest.mark.slow
def test_a_run_with_the_hand_over_interrupted_and_resumed_equals_the_uninterrupted_one(tmp_path):
    # the hand-over holds no state of its own: after the resume, each trial designs its gain from the same model
    sc = get_scenario("pendulum").replace(centres=20)
    settings = LearnSettings(seed=3, trials=3, search=PolicySearchSettings(max_iter=40, max_time_s=1e4),
                             handover=ho.HandoverSettings(mode="lqr"))
    reference = learn(sc, settings, tmp_path / "ref", log=None)
    with pytest.raises(KeyboardInterrupt):  # inside trial 3, after the checkpoint of trial 2 (its first hybrid)
        learn(sc, settings, tmp_path / "run", log=_InterruptAt("trial  3 (learned)"))
    resumed = learn(sc, settings, tmp_path / "run", log=None, resume=True)
    assert resumed.resumed_from == 3
    assert [t.handover for t in resumed.trials] == [t.handover for t in reference.trials]
    assert reference.trials[2].handover["used"] and reference.trials[3].handover["used"]
    for a, b in zip(resumed.trajectories, reference.trajectories):
        np.testing.assert_array_equal(a.states, b.states)
    saved = [ca.Function.load(str(d / "policy.casadi")) for d in (tmp_path / "ref", tmp_path / "run")]
    for x in (UPRIGHT + [0.01, -0.02], [1.0, 2.0]):
        assert float(saved[0](x)) == float(saved[1](x))
