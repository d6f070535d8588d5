"""Built-in controllers: valid actions for every registered controller, stabilisation, and mixed outcomes."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from vmorals_cli import registry
from vmorals_cli.controllers.lqr import PendulumLQR, linearise

#: The built-in controllers of one env ("<env>.<name>"; the env-free zero and random are tested in test_id_envs.py).
BUILTIN = sorted(
    (n, e) for n, e in registry.entries(registry.CONTROLLER_GROUP).items() if e.dist == "vmorals-cli" and "." in n
)


def run(env, ctrl, state, steps):
    obs, _ = env.reset(options={"state": state})
    ctrl.reset(obs)
    frames = getattr(ctrl, "uses_frames", False)  # vision-lqr: the frame of the current state, as collect gives it
    for _ in range(steps):
        a = ctrl.act(obs, env.render() if frames else None)
        assert env.action_space.contains(np.asarray(a, dtype=np.float32)), a
        obs, *_ = env.step(a)
    return obs


@pytest.mark.parametrize("qualified,entry", BUILTIN, ids=[n for n, _ in BUILTIN])
def test_controller_actions_in_space_and_mixed_outcomes(qualified, entry):
    env_name, _, short = qualified.rpartition(".")
    env = registry.load(registry.ENV_GROUP, env_name)()
    ctrl = registry.load(registry.CONTROLLER_GROUP, short, env=env_name)(env)
    outcomes = []
    for seed in range(30):
        s0 = env.sample_initial_state(np.random.default_rng(seed))
        outcomes.append(env.is_success(run(env, ctrl, s0, env.default_steps)))
    frac = float(np.mean(outcomes))
    assert 0.1 < frac < 0.9, f"{qualified}: success fraction {frac} is not mixed"


@pytest.mark.parametrize("env_name", ["pendulum", "cartpole", "acrobot"])
def test_stabilises_near_the_top(env_name):
    env = registry.load(registry.ENV_GROUP, env_name)()
    cls = registry.load(registry.CONTROLLER_GROUP, env.default_controller, env=env_name)
    ctrl = cls(env)
    s0 = np.zeros(len(env.state_names))
    s0[0 if env_name != "cartpole" else 1] = 0.05
    assert env.is_success(run(env, ctrl, s0, env.default_steps))


def test_lqr_closed_loop_stable_and_torque_limit_matters():
    from vmorals_cli.envs.pendulum import PendulumEnv

    env = PendulumEnv()
    ctrl = PendulumLQR(env)
    A, B = linearise(env, np.zeros(2), np.zeros(1))
    assert np.abs(np.linalg.eigvals(A)).max() > 1  # upright is unstable open loop
    assert np.abs(np.linalg.eigvals(A - B @ ctrl.K)).max() < 1
    # hanging still at the bottom: 1 N·m cannot lift 4.9 N·m of gravity torque directly
    assert not env.is_success(run(env, ctrl, np.array([np.pi - 1e-3, 0.0]), env.default_steps))


def test_cartpole_lqr_gives_up_past_its_cutoff_and_reset_rearms_it():
    from vmorals_cli.controllers.lqr import CartPoleLQR

    env = registry.load(registry.ENV_GROUP, "cartpole")(render_mode=None, size=16)
    ctrl = CartPoleLQR(env)
    obs, _ = env.reset(options={"state": np.array([0.0, 1.0, 0.0, 0.0])})  # pole 1 rad off: past 0.8
    ctrl.reset(obs)
    assert np.all(ctrl.act(obs, None) == 0.0)
    near = np.array([0.0, 0.1, 0.0, 0.0], dtype=np.float32)
    assert np.all(ctrl.act(near, None) == 0.0)  # latched: once given up, it stays off
    ctrl.reset(near)
    assert np.any(ctrl.act(near, None) != 0.0)  # a new trajectory re-arms it
    final = run(env, ctrl, np.array([0.0, 0.9, 0.0, 0.0]), 100)
    assert not env.is_success(final)  # a fallen pole stays fallen


def test_acrobot_options_reach_the_swing_up():
    from vmorals_cli.controllers.acrobot import AcrobotSwingUp

    env = registry.load(registry.ENV_GROUP, "acrobot")()
    default, tuned = AcrobotSwingUp(env), AcrobotSwingUp(env, ke=0.0, catch=10.0, r_diag=[2.0])
    assert (default.kp, default.kd, default.ke, default.catch, default.r_diag) == (20.0, 5.0, 8.0, 1000.0, (1.0,))
    assert (tuned.kp, tuned.ke, tuned.catch, tuned.r_diag) == (20.0, 0.0, 10.0, (2.0,))
    assert registry.option_names(AcrobotSwingUp) == (["kp", "kd", "ke", "catch", "q_diag", "r_diag", "cutoff"], False)
    with pytest.raises(TypeError):
        AcrobotSwingUp(env, nope=1)


def test_acrobot_balance_lqr_catches_a_small_lean_and_not_a_large_one():
    """The elbow-only LQR is offered on acrobot-balance (the swing-up's catch, alone): it holds a 0.02 rad lean all
    the way and lets a 0.1 rad one fall, which the env then ends early (terminated)."""
    from vmorals_cli.controllers.acrobot import AcrobotSwingUp
    from vmorals_cli.controllers.lqr import AcrobotLQR

    env = registry.load(registry.ENV_GROUP, "acrobot-balance")()
    assert registry.load(registry.CONTROLLER_GROUP, "lqr", env="acrobot-balance") is AcrobotLQR
    ctrl = AcrobotLQR(env)
    assert np.allclose(ctrl.K, AcrobotSwingUp(env).K)  # the same gains as the swing-up's catch

    def outcome(lean):
        obs, _ = env.reset(options={"state": np.array([lean, 0.0, 0.0, 0.0])})
        ctrl.reset(obs)
        for t in range(env.default_steps):
            obs, _, terminated, _, info = env.step(ctrl.act(obs, None))
            if terminated:
                return False, t
        return info["success"], t

    assert outcome(0.02) == (True, env.default_steps - 1)
    held, t = outcome(0.1)
    assert not held and t < env.default_steps - 1
