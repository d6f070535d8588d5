"""``cartpole.vision-lqr``: the state seen in the frames, frames only (never ``obs``), balance and fall, options."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from vmorals_cli import registry
from vmorals_cli.collect import make_controller, rollout, trajectory_seed
from vmorals_cli.controllers.lqr import CartPoleLQR
from vmorals_cli.controllers.vision import CartPoleVisionLQR, FrameEstimator
from vmorals_cli.envs.base import wrap_angle
from vmorals_cli.envs.cartpole import CartPoleEnv
from vmorals_cli.errors import PluginError

#: The spec of the entry point (pyproject.toml): tests load it by spec, so they pass before `pip install -e`.
SPEC = "vmorals_cli.controllers.vision:CartPoleVisionLQR"


@pytest.fixture(scope="module")
def env():
    e = CartPoleEnv(render_mode="rgb_array", size=64)
    yield e
    e.close()


@pytest.fixture(scope="module")
def ctrl(env):
    return CartPoleVisionLQR(env)


def test_the_entry_point_names_this_class():
    table = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    value = table["project"]["entry-points"]["vmorals.controllers"]["cartpole.vision-lqr"]
    assert value == SPEC and registry.load_spec(value, "controller") is CartPoleVisionLQR
    assert registry.option_names(CartPoleVisionLQR) == (["smoothing", "q_diag", "r_diag", "cutoff"], False)


def test_the_estimate_recovers_x_and_theta_at_64_px(env, ctrl):
    """Frames rendered at 40 known states: RMS error under 1 cm and 0.02 rad (measured 0.5 cm, 0.010 rad)."""
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(40):
        s = np.array([rng.uniform(-1, 1), rng.uniform(-0.8, 0.8), rng.uniform(-1, 1), rng.uniform(-2, 2)])
        env.set_state(s)
        x, theta = ctrl.estimator.estimate(env.render())
        errors.append([x - s[0], wrap_angle(theta - s[1])])
    e = np.abs(np.array(errors))
    rms = np.sqrt(np.mean(e**2, axis=0))
    assert rms[0] < 0.01 and rms[1] < 0.02, rms
    assert e[:, 0].max() < 0.03 and e[:, 1].max() < 0.05, e.max(0)
    env.set_state([0.0, 2.5, 0.0, 0.0])  # past the calibrated range (a fallen pole): still the right side
    assert 2.2 < ctrl.estimator.estimate(env.render())[1] < 2.8


def test_rates_are_finite_differences_of_the_frames(env):
    c = CartPoleVisionLQR(env)
    c.reset(None)
    env.set_state([0.0, 0.1, 0.0, 0.0])
    first = c.estimate(env.render())
    assert first[2] == first[3] == 0.0  # no previous frame
    env.set_state([0.05, 0.15, 0.0, 0.0])
    second = c.estimate(env.render())
    assert second[2] == pytest.approx((second[0] - first[0]) / env.control_dt)
    assert second[3] == pytest.approx((second[1] - first[1]) / env.control_dt)
    assert second[2] == pytest.approx(1.0, abs=0.3) and second[3] == pytest.approx(1.0, abs=0.5)


class GarbageObs(CartPoleEnv):
    """The cart-pole whose observations are noise: the frames (and the recorded states) are the true ones."""

    def _garbage(self):
        return np.random.default_rng(int(1e6 * self.data.time)).normal(0, 5, 4)

    def reset(self, **kwargs):
        _, info = super().reset(**kwargs)
        return self._garbage(), info

    def step(self, action):
        _, r, term, trunc, info = super().step(action)
        return self._garbage(), r, term, trunc, info


def test_it_acts_on_the_frames_only_never_on_obs(env, ctrl):
    other = GarbageObs(render_mode="rgb_array", size=64)
    lqr = CartPoleLQR(other)
    for i in range(2):
        seed = trajectory_seed(0, i)
        plain = rollout(env, ctrl, "vision-lqr", 30, seed, i)
        fooled = rollout(other, ctrl, "vision-lqr", 30, seed, i)
        assert np.array_equal(plain.actions, fooled.actions) and np.array_equal(plain.states, fooled.states)
        # the garbage does reach the controllers: the state LQR acts differently on it
        assert not np.array_equal(rollout(other, lqr, "lqr", 30, seed, i).actions, plain.actions)
    other.close()


def test_step_k_sees_the_frame_of_state_k(env):
    """No future information: the frame act() gets at step t is the render of states[t], the state the action is
    applied from (rollout's order: render, act, step)."""

    class Recording(CartPoleVisionLQR):
        def act(self, obs, frame=None):
            self.seen.append(frame.copy())
            return super().act(obs, frame)

    rec = Recording(env)
    rec.seen = []
    traj = rollout(env, rec, "vision-lqr", 12, trajectory_seed(0, 5), 5)
    assert len(rec.seen) == 12 and all(np.array_equal(f, traj.frames[t]) for t, f in enumerate(rec.seen))
    x, theta = rec.estimator.estimate(rec.seen[7])
    assert abs(x - traj.states[7, 0]) < 0.03 and abs(theta - traj.states[7, 1]) < 0.05


def test_it_balances_from_a_small_start_and_fails_from_a_big_one(env, ctrl):
    def final(state):
        traj = rollout(env, ctrl, "vision-lqr", 100, 0, 0, init=lambda rng, e: np.array(state, dtype=float))
        return traj.label, traj.states[-1]

    label, end = final([0.3, 0.2, 0.0, 0.5])
    assert label == 1 and abs(end[0]) < 0.1 and abs(end[1]) < 0.05
    label, end = final([0.0, 0.7, 1.0, 2.0])  # the force limit cannot catch it: past the cut-off, it gives up
    assert label == 0 and abs(wrap_angle(end[1])) > 0.8 and ctrl.given_up


def test_bad_options_and_frames_are_one_line(env, cli):
    with pytest.raises(PluginError, match=r"failed to build: ValueError: smoothing must be a number in \[0, 1\)"):
        make_controller(SPEC, "cartpole", env, {"smoothing": 1.5})
    res = cli("collect", "--env", "cartpole", "--controller", SPEC, "--controller-option", "smoothing=yes", "-n", "1")
    assert res.exit_code == 1 and "smoothing must be a number in [0, 1), got 'yes'" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = cli("collect", "--env", "cartpole", "--controller", SPEC, "--controller-option", "nope=1", "-n", "1")
    assert res.exit_code == 1 and "its options: smoothing, q_diag, r_diag, cutoff" in res.output
    small = CartPoleEnv(render_mode="rgb_array", size=16)
    with pytest.raises(ValueError, match="covers no pixel of a 16 px frame"):
        FrameEstimator(small)
    small.close()
    c = CartPoleVisionLQR(env, smoothing=0.5)
    assert c.smoothing == 0.5 and CartPoleVisionLQR.smoothing == 0.0
    with pytest.raises(ValueError, match="got none"):
        c.act(np.zeros(4), None)
    with pytest.raises(ValueError, match="calibrated for frames of 64 px"):
        c.act(np.zeros(4), np.zeros((32, 32, 3), np.uint8))


def test_building_leaves_the_env_state_alone(env):
    env.set_state([0.4, -0.3, 0.2, 0.1])
    CartPoleVisionLQR(env)
    assert np.allclose(env.get_state(), [0.4, -0.3, 0.2, 0.1])
