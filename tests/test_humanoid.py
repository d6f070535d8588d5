"""The built-in humanoid (envs/humanoid.py) and its balance controller (controllers/humanoid.py).

The env and controller are named by module:attr here, so that the tests run before the package's entry points
(``humanoid``, ``humanoid.balance``) are installed; test_entry_points checks that pyproject.toml names these.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from vmorals_cli.controllers.humanoid import HumanoidBalance
from vmorals_cli.envs.base import segmentation_mask, system_geoms
from vmorals_cli.envs.humanoid import HumanoidEnv

ENV = "vmorals_cli.envs.humanoid:HumanoidEnv"
CTRL = "vmorals_cli.controllers.humanoid:HumanoidBalance"


@pytest.fixture(scope="module")
def env():
    e = HumanoidEnv(render_mode="rgb_array", size=32)
    yield e
    e.close()


def rotation_from(settled: np.ndarray, state: np.ndarray) -> tuple[float, np.ndarray]:
    """(angle, unit axis) of the rotation that takes the settled body's orientation to the state's."""
    inv, rel = np.zeros(4), np.zeros(4)
    mujoco.mju_negQuat(inv, settled[3:7])
    mujoco.mju_mulQuat(rel, np.asarray(state[3:7], dtype=np.float64), inv)
    rel *= np.sign(rel[0]) or 1.0
    angle = 2 * np.arctan2(np.linalg.norm(rel[1:]), rel[0])
    return float(angle), rel[1:] / (np.linalg.norm(rel[1:]) or 1.0)


def rollout(env, ctrl, state, steps):
    obs, _ = env.reset(options={"state": state})
    for _ in range(steps):
        obs = env.step(ctrl.act(obs))[0]
    return obs


def test_state_layout_free_joint(env):
    names = env.state_names
    assert len(names) == env.model.nq + env.model.nv == 55
    assert names[:7] == ("root_x", "root_y", "root_z", "root_qw", "root_qx", "root_qy", "root_qz")
    mask = env.angle_mask()
    assert not mask[:7].any() and mask[7:28].all() and not mask[28:].any()  # the quaternion is no angle


def test_state_round_trips_and_obs_is_state(env):
    s = env.sample_initial_state(np.random.default_rng(3))
    s[28:] = np.linspace(-0.5, 0.5, 27)  # some velocities too
    env.set_state(s)
    np.testing.assert_allclose(env.get_state(), s, atol=1e-12)
    obs, _ = env.reset(seed=1, options={"state": s})
    np.testing.assert_allclose(obs, s, atol=1e-12)
    obs2 = env.step(np.zeros(env.action_space.shape, dtype=np.float32))[0]
    np.testing.assert_array_equal(obs2, env.get_state())
    assert not np.allclose(obs2, s)


def test_initial_states_seeded_and_tilted_as_drawn(env):
    a = env.sample_initial_state(np.random.default_rng(7))
    b = env.sample_initial_state(np.random.default_rng(7))
    c = env.sample_initial_state(np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert HumanoidEnv(size=32).settled_state().tobytes() == env.settled_state().tobytes()  # deterministic settle
    # reset(seed) draws from the same distribution, seeded
    r1, _ = env.reset(seed=11)
    r2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(r1, r2)
    settled = env.settled_state()
    lo, hi = env.tilt_range
    for seed in range(20):
        s = env.sample_initial_state(np.random.default_rng(seed))
        angle, axis = rotation_from(settled, s)
        assert lo - 1e-9 <= angle <= hi + 1e-9 and abs(axis[2]) < 1e-9  # about a horizontal axis
        np.testing.assert_array_equal(s[7:], settled[7:])  # joints and velocities as settled
    # a tilt is the rotation it names: the angle, and the top moves toward the heading
    for tilt, heading in [(0.2, 0.0), (0.1, 2.0), (0.3, -1.0)]:
        s = env.tilted(tilt, heading)
        angle, axis = rotation_from(settled, s)
        assert angle == pytest.approx(tilt, abs=1e-9)
        np.testing.assert_allclose(axis, [-np.sin(heading), np.cos(heading), 0.0], atol=1e-9)
        assert env.up_angle(s) == pytest.approx(tilt, abs=0.02)  # the settled torso is within 0.012 rad of vertical
        head = env._kinematics(s).xpos[env._head, :2].copy()
        move = head - env._kinematics(settled).xpos[env._head, :2]
        assert np.arctan2(move[1], move[0]) == pytest.approx(heading, abs=0.05)
        assert env._lowest(s) == pytest.approx(env._lowest(settled), abs=1e-9)  # no foot inside the floor
        assert np.linalg.norm(s[3:7]) == pytest.approx(1.0, abs=1e-12)


def test_balance_keeps_standing_and_a_big_tilt_falls(env):
    ctrl = HumanoidBalance(env)
    stand = rollout(env, ctrl, env.tilted(0.0, 0.0), 80)
    assert env.is_success(stand) and env.head_height(stand) > 1.4
    fallen = rollout(env, ctrl, env.tilted(0.4, 1.0), 200)
    assert not env.is_success(fallen) and env.head_height(fallen) < 0.5
    # without the controller the settled body falls too: the controller is what holds it
    class Zero:
        def act(self, obs):
            return np.zeros(21, dtype=np.float32)
    assert not env.is_success(rollout(env, Zero(), env.tilted(0.0, 0.0), 200))


def test_controller_is_a_function_of_the_observation(env):
    ctrl = HumanoidBalance(env)
    s = env.tilted(0.1, 0.5)
    env.set_state(env.tilted(0.3, -2.0))  # the env's own physics elsewhere
    a = ctrl.act(s)
    np.testing.assert_array_equal(a, ctrl.act(s))
    np.testing.assert_array_equal(a, HumanoidBalance(env).act(s))
    assert a.shape == (21,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(env.get_state()[3:7], env.tilted(0.3, -2.0)[3:7])  # untouched
    with pytest.raises(ValueError, match="com_kp"):
        HumanoidBalance(env, com_kp="x")


def test_size_under_32_refused_in_one_line(cli):
    with pytest.raises(ValueError, match="at least 32"):
        HumanoidEnv(size=16)
    r = cli("collect", "--env", ENV, "--controller", CTRL, "--size", "16", "-n", "1")
    assert r.exit_code == 2
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "--size must be at least 32" in lines[0] and "humanoid" in lines[0]
    assert not (cli.project / "data").exists()


def test_segmentation_mask_excludes_the_floor():
    env = HumanoidEnv(render_mode="rgb_array", size=32, camera="side")
    try:
        env.reset(seed=0)
        floor = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        geoms = system_geoms(env.model)
        assert not geoms[floor] and geoms.sum() == env.model.ngeom - 1
        seg = env.render_segmentation()
        assert not (seg[..., 0] == floor).any()  # not drawn by default
        env.model.geom_rgba[floor, 3] = 1.0  # draw it: it shows, and the mask still leaves it out
        seg = env.render_segmentation()
        on_floor = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg[..., 0] == floor)
        mask = segmentation_mask(seg, geoms)
        assert on_floor.sum() > 50 and mask.sum() > 30
        assert not (mask & on_floor).any()
    finally:
        env.close()


def test_default_view_frames_the_body_whatever_came_before(env):
    """The tracking camera: a state's frame does not depend on the states rendered before it, and a fallen body
    stays inside the frame."""
    s = env.tilted(0.1, 1.0)
    env.set_state(s)
    first = env.render()
    env.set_state(env.tilted(0.3, -2.0))
    env.render()
    env.set_state(s)
    np.testing.assert_array_equal(env.render(), first)
    fallen = rollout(env, HumanoidBalance(env), env.tilted(0.4, 2.5), 120)
    env.set_state(fallen)
    mask = segmentation_mask(env.render_segmentation(), system_geoms(env.model))
    assert mask.sum() > 20
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    assert (env.render().max(axis=-1) > 0).sum() >= mask.sum()  # black background, the body drawn


def test_collect_end_to_end(cli):
    r = cli("collect", "--env", ENV, "--controller", CTRL, "-n", "2", "--steps", "4", "--size", "32")
    assert r.exit_code == 0, r.output
    import json

    from vmorals_cli.data import load_trajectory

    manifest = json.loads((cli.project / "manifest.json").read_text())
    rec = manifest["stages"]["data"]
    assert rec["angles"] == [False] * 7 + [True] * 21 + [False] * 27
    assert "segmentation" in rec
    t = load_trajectory(cli.project / "data" / "traj_00000.npz")
    assert t.frames.shape == (5, 32, 32, 3) and t.states.shape == (5, 55) and t.segmentation.any()
    assert t.label == 1  # four steps from a tilt of at most 0.25 rad: not yet fallen


def test_entry_points_named_in_pyproject():
    from vmorals_cli.registry import load_spec

    py = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]["entry-points"]
    assert load_spec(py["vmorals.envs"]["humanoid"], "environment") is HumanoidEnv
    assert load_spec(py["vmorals.controllers"]["humanoid.balance"], "controller") is HumanoidBalance
