"""Every registered environment: gymnasium's check_env, determinism per seed, the state/render contract."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vmorals_cli import registry

ENV_NAMES = sorted(n for n, e in registry.entries(registry.ENV_GROUP).items() if e.dist == "vmorals-cli")


def _own_model(name):
    from vmorals_cli.envs.base import ControlEnv

    return issubclass(registry.load(registry.ENV_GROUP, name), ControlEnv)


#: The built-ins over a model of their own (ControlEnv: state_names on the class, upright = all zeros); the humanoid
#: is dm_control's model behind DmcEnv (tests/test_humanoid.py checks its state, starts and success).
CONTROL_ENV_NAMES = [n for n in ENV_NAMES if _own_model(n)]


def make(name, size=16):
    """The env at ``size`` px, or at its smallest frame size (``min_size``, the humanoid's 32) when that is larger."""
    cls = registry.load(registry.ENV_GROUP, name)
    return cls(render_mode="rgb_array", size=max(size, getattr(cls, "min_size", 0)))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_check_env(name):
    env = make(name)
    check_env(env, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("name", ENV_NAMES)
def test_deterministic_per_seed(name):
    def rollout(seed):
        env = make(name)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(10):
            out.append(env.step(env.action_space.sample())[0])
        frame = env.render()
        env.close()
        return np.array(out), frame

    a, fa = rollout(3)
    b, fb = rollout(3)
    c, _ = rollout(4)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)
    assert not np.allclose(a[0], c[0])


@pytest.mark.parametrize("name", CONTROL_ENV_NAMES)
def test_state_contract_and_render(name):
    env = make(name, size=24)
    cls = type(env)
    if cls.default_controller.startswith("sb3:@"):  # a policy shipped with vmorals (tests/test_shipped.py)
        from vmorals_cli import policies

        assert cls.default_controller.removeprefix("sb3:@") in policies.shipped()
    else:
        assert cls.default_controller in registry.controller_names(name)
    assert cls.default_steps > 0 and cls.control_dt > 0
    n = len(cls.state_names)
    rng = np.random.default_rng(0)
    s = env.sample_initial_state(rng)
    assert s.shape == (n,)
    env.set_state(s)
    np.testing.assert_allclose(env.get_state(), s, atol=1e-12)
    f1 = env.render()
    assert f1.shape == (24, 24, 3) and f1.dtype == np.uint8
    upright = np.zeros(n)
    down = np.zeros(n)
    down[list(cls.state_names).index(cls.state_names[1] if name == "cartpole" else cls.state_names[0])] = np.pi
    assert env.is_success(upright) and not env.is_success(down)
    env.set_state(down)
    f2 = env.render()
    assert (f1 != f2).any(), "the frame must show the state"
    # the system is visible and the background is the declared colour
    assert (np.abs(f2.astype(int) - cls.background_rgb).max(axis=2) > 40).mean() > 0.005
    assert tuple(f2[0, 0]) == tuple(cls.background_rgb)
    # reset from a given state
    obs, _ = env.reset(seed=1, options={"state": s})
    np.testing.assert_allclose(obs, s, atol=1e-12)
    env.close()


@pytest.mark.parametrize("name", ENV_NAMES)
def test_hinges_and_angle_mask(name):
    from vmorals_cli.envs.base import env_angle_mask

    env = make(name)
    nq = env.model.nq
    assert env.hinges.dtype == bool and env.hinges.shape == (nq,)
    mask = env.angle_mask()
    assert mask.shape == (len(env.state_names),) and not mask[nq:].any()
    np.testing.assert_array_equal(mask[:nq], env.hinges)
    np.testing.assert_array_equal(env_angle_mask(env), mask)
    # exactly the angle columns are wrapped by get_state
    s = np.full(len(env.state_names), 0.25)
    s[mask] += 2 * np.pi
    env.set_state(s)
    np.testing.assert_allclose(env.get_state(), np.full(len(env.state_names), 0.25), atol=1e-12)
    env.close()
    expected = {"pendulum": [True, False], "cartpole": [False, True, False, False],
                "acrobot": [True, True, False, False], "acrobot-balance": [True, True, False, False]}
    if name in expected:
        assert mask.tolist() == expected[name]


def test_env_angle_mask_of_an_env_that_does_not_say():
    from vmorals_cli.envs.base import env_angle_mask

    class Plain:
        state_names = ("a", "b", "c")

    assert env_angle_mask(Plain()).tolist() == [False, False, False]


def test_acrobot_balance_starts_at_rest_and_ends_when_the_tip_falls():
    from vmorals_cli.envs.acrobot import tip_height

    env = make("acrobot-balance")
    w = env.start_width
    starts = np.array([env.sample_initial_state(np.random.default_rng(i)) for i in range(50)])
    assert np.all(np.abs(starts[:, :2]) <= w) and np.all(starts[:, 2:] == 0) and starts[:, :2].std() > w / 4
    env.reset(seed=0, options={"state": np.array([0.3, 0.0, 0.0, 0.0])})  # leaning, no torque: it falls
    heights = []
    for t in range(100):
        s, _, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        heights.append(tip_height(s))
        assert info["success"] == (heights[-1] >= env.fall_height) and not truncated
        if terminated:
            break
    assert terminated and 0 < t < 60, "released 0.3 rad off upright, the acrobot falls within 3 s"
    assert heights[-1] < env.fall_height <= min(heights[:-1])
    assert env.is_success(np.zeros(4)) and not env.is_success(np.array([np.pi / 2, 0.0, 0.0, 0.0]))
    env.close()
