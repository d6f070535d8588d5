"""Environments by id (gym:<id>, dmc:<domain>-<task>), success predicates, --init, --camera, the zero and random
controllers, and their bad inputs; a gym: and a dmc: env through collect -> mask -> train -> graph -> roa -> score
on the CLI (real MuJoCo, tiny sizes)."""

from __future__ import annotations

import json
import os
import sys
import textwrap

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli import registry
from vmorals_cli.cli.app import app
from vmorals_cli.collect import trajectory_seed
from vmorals_cli.data import TRAJ_KEYS, load_trajectory
from vmorals_cli.errors import PluginError
from vmorals_cli.project import Project

runner = CliRunner()
GYM = "gym:InvertedPendulum-v5"
DMC = "dmc:cartpole-balance"

#: A user's module of initial-state and success functions (written to a folder put on sys.path).
RULES = textwrap.dedent('''
    import numpy as np

    def _widen(env, joint, width, rng):
        state = env.get_state()
        state[list(env.state_names).index(joint)] = rng.uniform(-width, width)
        return state

    def wide_gym(rng, env):
        return _widen(env, "hinge", 0.2, rng)

    def wide_dmc(rng, env):
        return _widen(env, "hinge_1", 0.3, rng)

    def wide_pendulum(rng, env):
        return np.array([rng.uniform(-0.05, 0.05), 0.0])

    def short_init(rng, env):
        return [0.0]

    def right(state):
        return bool(state[1] > 0)

    def survived_three(trajectory):
        assert trajectory["states"].shape[0] == trajectory["actions"].shape[0]
        return trajectory["terminated_at"] is None or trajectory["terminated_at"] in (-1,) or trajectory["terminated_at"] > 3

    def as_int(state):
        return 1

    def raises(state):
        raise ValueError("boom")
''')


@pytest.fixture(scope="module")
def rules(tmp_path_factory):
    folder = tmp_path_factory.mktemp("userpkg")
    (folder / "vm14_rules.py").write_text(RULES)
    sys.path.insert(0, str(folder))
    yield "vm14_rules"
    sys.path.remove(str(folder))
    sys.modules.pop("vm14_rules", None)


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(res, code=None, *needles):
    assert res.exit_code != 0 and (code is None or res.exit_code == code), res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.strip().splitlines() if "WARN" not in ln and "logger." not in ln]
    assert len(lines) == 1, res.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def small(env, *more, n=3, steps=5):
    return ["collect", "--env", env, "-n", n, "--steps", steps, "--size", 16, "--no-progress", *more]


# ----------------------------------------------------------------------------------------------------- adapters
def test_gym_adapter_state_is_qpos_qvel_and_reset_is_the_envs_own_seeded():
    import gymnasium as gym

    env = registry.load(registry.ENV_GROUP, GYM)(render_mode="rgb_array", size=24)
    try:
        assert env.state_names == ("slider", "hinge", "slider_dot", "hinge_dot")
        assert env.angle_mask().tolist() == [False, True, False, False]
        obs, _ = env.reset(seed=7)
        ref = gym.make("InvertedPendulum-v5")
        ref_obs, _ = ref.reset(seed=7)
        np.testing.assert_array_equal(obs, ref_obs)  # the env's own reset, its own observation
        np.testing.assert_allclose(env.get_state(), np.concatenate([ref.unwrapped.data.qpos, ref.unwrapped.data.qvel]))
        frame = env.render()
        assert frame.shape == (24, 24, 3) and frame.dtype == np.uint8
        target = np.array([0.1, -0.2, 0.3, 0.4])
        env.set_state(target)
        np.testing.assert_allclose(env.get_state(), target)
        assert not np.array_equal(env.render(), frame)  # set_state runs mj_forward: the frame shows it
        obs, _ = env.reset(seed=1, options={"state": target})
        np.testing.assert_allclose(obs, target)  # InvertedPendulum's observation is qpos, qvel
        assert env.control_dt == pytest.approx(0.04)
    finally:
        env.close()


def test_dmc_adapter_seeds_like_suite_load_and_renders_at_size():
    from dm_control import suite

    env = registry.load(registry.ENV_GROUP, DMC)(render_mode="rgb_array", size=20)
    try:
        assert env.state_names == ("slider", "hinge_1", "slider_dot", "hinge_1_dot")
        for seed in (0, 12345):
            env.reset(seed=seed)
            ref = suite.load("cartpole", "balance", task_kwargs={"random": seed})
            ref.reset()
            np.testing.assert_array_equal(env.data.qpos, ref.physics.data.qpos)
        frame = env.render()
        assert frame.shape == (20, 20, 3) and frame.dtype == np.uint8
        env.set_state(np.array([0.2, 0.5, 0.0, 0.0]))
        np.testing.assert_allclose(env.get_state(), [0.2, 0.5, 0.0, 0.0])
        obs, reward, terminated, truncated, _ = env.step(np.zeros(1))
        assert obs.shape == env.observation_space.shape and not terminated and not truncated
        assert env.control_dt == pytest.approx(0.01)
    finally:
        env.close()


@pytest.mark.parametrize("name,needles", [
    ("gym:InvertedPendulm-v5", ["unknown gymnasium env id", "Did you mean 'gym:InvertedPendulum-v5'"]),
    ("gym:invertedpendulum-v5", ["Did you mean 'gym:InvertedPendulum-v5'"]),
    ("dmc:cartpole-balanse", ["unknown dm_control task", "Did you mean 'dmc:cartpole-balance'"]),
    ("dmc:cartpole", ["unknown dm_control task"]),
    ("gym:CartPole-v1", ["not a MuJoCo env", "only MuJoCo envs", "vmorals import", "no state reference"]),
    ("gym:some_module:Env-v0", ["registered gymnasium id"]),
])
def test_unusable_ids_are_one_line(name, needles):
    with pytest.raises(PluginError) as err:
        registry.load(registry.ENV_GROUP, name)
    assert "\n" not in str(err.value)
    for needle in needles:
        assert needle in str(err.value)


def test_env_without_rgb_array_rendering_is_refused(tmp_path):
    import gymnasium as gym

    class HumanOnly(gym.Env):
        metadata = {"render_modes": ["human"]}

    gym.register(id="Vm14HumanOnly-v0", entry_point=HumanOnly)
    try:
        res = cli("-p", tmp_path, *small("gym:Vm14HumanOnly-v0", "-c", "zero", "--success", "alive"))
        one_line_error(res, 1, "no rgb_array rendering", "human")
        assert not (tmp_path / "data").exists()
    finally:
        gym.registry.pop("Vm14HumanOnly-v0")


# ----------------------------------------------------------------------------------------- collect by id: rules
def test_early_termination_repeats_the_last_frame_and_records_terminated_at(tmp_path):
    res = cli("-p", tmp_path, *small(GYM, "-c", "random", "--success", "alive", n=4, steps=40))
    assert res.exit_code == 0, res.output
    assert "terminated early" in res.output
    proj = Project(tmp_path)
    seen = 0
    for i in range(4):
        t = load_trajectory(proj.traj_path(i))
        assert t.frames.shape == (41, 16, 16, 3) and t.states.shape == (41, 4) and t.seed == trajectory_seed(0, i)
        k = t.terminated_at
        assert k is not None and (k == -1 or 1 <= k <= 40)
        assert t.label == int(k == -1)  # alive: never terminated
        if k > 0:
            seen += 1
            assert abs(t.states[k, 1]) > 0.2  # InvertedPendulum ends when the pole leaves +-0.2 rad
            assert np.all(t.states[k:] == t.states[k]) and np.all(t.frames[k:] == t.frames[k])
            assert np.all(t.actions[k:] == 0) and np.any(t.actions[:k] != 0)
    assert seen > 0  # a random controller drops the pole within 40 steps
    rec = proj.record("data")
    assert rec["params"]["env"] == GYM and rec["params"]["success"] == "alive"
    assert rec["figures"]["terminated_early"] == seen
    assert rec["state_names"] == ["slider", "hinge", "slider_dot", "hinge_dot"]
    assert rec["angles"] == [False, True, False, False]


def test_random_controller_does_not_depend_on_workers(tmp_path):
    args = small(DMC, "-c", "random", "--success", "upright:hinge_1", n=3, steps=4)
    assert cli("-p", tmp_path / "a", *args, "--workers", "1").exit_code == 0
    res = cli("-p", tmp_path / "b", *args, "--workers", "2")
    assert res.exit_code == 0, res.output
    for i in range(3):
        a = load_trajectory(Project(tmp_path / "a").traj_path(i))
        b = load_trajectory(Project(tmp_path / "b").traj_path(i))
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.frames, b.frames)
    actions = [load_trajectory(Project(tmp_path / "a").traj_path(i)).actions[:-1] for i in range(3)]
    assert not np.array_equal(actions[0], actions[1]) and np.all(np.abs(actions[0]) <= 1)


def test_zero_and_random_controllers():
    from vmorals_cli.controllers.basic import RandomController, ZeroController

    env = registry.load(registry.ENV_GROUP, GYM)()
    try:
        assert np.all(ZeroController(env).act(np.zeros(4)) == 0)
        ctrl = RandomController(env, seed=3)
        ctrl.reset(np.ones(4))
        a = [ctrl.act(None) for _ in range(5)]
        ctrl.reset(np.ones(4))
        np.testing.assert_array_equal(a, [ctrl.act(None) for _ in range(5)])  # re-seeded per start
        assert all(env.action_space.contains(x) for x in a)
        with pytest.raises(ValueError, match="seed"):
            RandomController(env, seed=-1)
    finally:
        env.close()
    assert {"random", "zero"} <= set(registry.controller_names(GYM)) and "lqr" not in registry.controller_names(GYM)


def test_camera_by_name_and_id_and_a_bad_camera(tmp_path):
    env_cls = registry.load(registry.ENV_GROUP, DMC)
    frames = {}
    for cam in (None, "0", "lookatcart", "1"):
        env = env_cls(render_mode="rgb_array", size=16, **({} if cam is None else {"camera": cam}))
        env.reset(seed=0)
        frames[cam] = env.render()
        env.close()
    assert np.array_equal(frames[None], frames["0"]) and np.array_equal(frames["lookatcart"], frames["1"])
    assert not np.array_equal(frames[None], frames["1"])
    res = cli("-p", tmp_path, *small(DMC, "-c", "zero", "--success", "alive", "--camera", "nope"))
    one_line_error(res, 1, "no camera named 'nope'", "lookatcart")
    res = cli("-p", tmp_path, *small("pendulum", "--camera", "7"))
    one_line_error(res, 1, "camera id 7 is out of range", "side")
    res = cli("-p", tmp_path / "side", *small("pendulum", "--camera", "side"))
    assert res.exit_code == 0, res.output


def test_a_free_camera_placed_by_a_table(tmp_path):
    """`--camera "{distance = .., lookat = [..], ..}"`: a free camera of the model placed as the table says, on a gym
    env, a dm_control task and a built-in; closer means more of the system in the frame; an empty table is the
    model's default free view (gym: the same frame as --camera -1); a bad table is one line."""
    from vmorals_cli.envs.base import segmentation_mask, system_geoms

    def seen(name, cam, state=None):
        env = registry.load(registry.ENV_GROUP, name)(render_mode="rgb_array", size=32, camera=cam)
        try:
            env.reset(seed=0)
            frame = env.render()
            pixels = int(segmentation_mask(env.render_segmentation(), system_geoms(env.model)).sum())
            return frame, pixels
        finally:
            env.close()

    for name, lookat in (("gym:InvertedDoublePendulum-v5", "[0, 0, 0.5]"), (DMC, "[0, 0, 1]"), ("pendulum", "[0, 0, 0]")):
        near = seen(name, f"{{distance = 1.5, lookat = {lookat}, elevation = 0, azimuth = 90}}")[1]
        far = seen(name, f"{{distance = 4.5, lookat = {lookat}, elevation = 0, azimuth = 90}}")[1]
        assert near > 2 * far > 0, (name, near, far)
    assert np.array_equal(seen("gym:InvertedDoublePendulum-v5", "{}")[0], seen("gym:InvertedDoublePendulum-v5", "-1")[0])
    for bad, text in (("{distance = -1}", "distance must be positive"), ("{zoom = 2}", "bad field zoom"),
                      ("{distance = ", "is not a TOML table"), ("{lookat = [0, 1]}", "bad field lookat")):
        one_line_error(cli("-p", tmp_path / "bad", *small("pendulum", "--camera", bad)), 2, text)  # a usage error, from check()


# ------------------------------------------------------------------------------------------- success and init
def test_builtin_success_rules_and_user_functions(tmp_path, rules):
    # upright:<joint> on a built-in env, by joint name of its model or by state name; the default rule's tolerance
    from vmorals_cli.success import UPRIGHT_TOL, make_predicate

    from vmorals_cli.envs.pendulum import PendulumEnv

    env = PendulumEnv()
    for spec in ("upright:hinge", "upright:theta"):
        pred = make_predicate(spec, env)
        assert pred({"final_state": np.array([UPRIGHT_TOL - 0.01, 5.0])}) is True
        assert pred({"final_state": np.array([UPRIGHT_TOL + 0.01, 0.0])}) is False
        assert pred({"final_state": np.array([2 * np.pi - 0.05, 0.0])}) is True  # wrapped
    assert make_predicate("upright:hinge:0.5", env)({"final_state": np.array([0.4, 0.0])}) is True
    with pytest.raises(PluginError, match="no hinge joint 'omega'"):
        make_predicate("upright:omega", env)

    # the labels come from the rule, stored in the record; the default (no --success) stays the env's is_success
    res = cli("-p", tmp_path / "up", *small("pendulum", "--success", "upright:hinge:0.3"))
    assert res.exit_code == 0, res.output
    proj = Project(tmp_path / "up")
    assert proj.record("data")["params"]["success"] == "upright:hinge:0.3"
    for i in range(3):
        t = load_trajectory(proj.traj_path(i))
        assert t.label == int(abs(t.states[-1, 0]) <= 0.3) and t.terminated_at is None

    # module:fn on the final state, and on the whole trajectory (a parameter named `trajectory`)
    res = cli("-p", tmp_path / "fn", *small(GYM, "-c", "zero", "--success", f"{rules}:right", "--init",
                                           f"{rules}:wide_gym", n=4))
    assert res.exit_code == 0, res.output
    for i in range(4):
        t = load_trajectory(Project(tmp_path / "fn").traj_path(i))
        assert t.label == int(t.states[-1, 1] > 0)
    res = cli("-p", tmp_path / "traj", *small(GYM, "-c", "random", "--success", f"{rules}:survived_three", n=4,
                                             steps=10))
    assert res.exit_code == 0, res.output
    for i in range(4):
        t = load_trajectory(Project(tmp_path / "traj").traj_path(i))
        assert t.label == int(t.terminated_at == -1 or t.terminated_at > 3)


@pytest.mark.parametrize("spec,code,needles", [
    ("no_such_module_xyz:fn", 1, ["failed to import", "no_such_module_xyz"]),
    ("{rules}:as_int", 1, ["returned 1 (int), not a bool"]),
    ("{rules}:raises", 1, ["failed: ValueError: boom"]),
    ("{rules}:nothing_here", 1, ["has no attribute"]),
    ("upright:", 2, ["upright:<joint>"]),
    ("upright:hinge:-1", 2, ["tolerance"]),
    ("upright:hinge:x", 2, ["not a number"]),
    ("upright:slider", 1, ["'slider' is not a hinge"]),
    ("nonsense", 2, ["not a rule or a package.module:fn"]),
])
def test_bad_success_specs_are_one_line_and_keep_the_dataset(tmp_path, rules, spec, code, needles):
    proj = tmp_path / "p"
    assert cli("-p", proj, *small(GYM, "-c", "zero", "--success", "alive")).exit_code == 0
    before = {p.name: p.read_bytes() for p in (proj / "data").iterdir()}
    manifest = (proj / "manifest.json").read_text()
    res = cli("-p", proj, *small(GYM, "-c", "zero", "--success", spec.format(rules=rules), "--force"))
    one_line_error(res, code, *needles)
    # refused before anything is touched (a predicate of the user's is tried on trajectory 0 first), even with --force
    assert {p.name: p.read_bytes() for p in (proj / "data").iterdir()} == before
    assert (proj / "manifest.json").read_text() == manifest


def test_id_envs_need_success_and_a_controller(tmp_path):
    one_line_error(cli("-p", tmp_path, *small(GYM, "-c", "zero")), 2, "--success", "alive", "upright:<joint>")
    one_line_error(cli("-p", tmp_path, *small(DMC, "--success", "alive")), 2, "no default controller", "random",
                   "zero")
    assert not (tmp_path / "data").exists()


def test_init_draws_the_initial_state_and_bad_init_is_one_line(tmp_path, rules):
    res = cli("-p", tmp_path / "a", *small("pendulum", "--init", f"{rules}:wide_pendulum"))
    assert res.exit_code == 0, res.output
    rec = Project(tmp_path / "a").record("data")
    assert rec["params"]["init"] == f"{rules}:wide_pendulum"
    import importlib

    mod = importlib.import_module(rules)
    for i in range(3):
        t = load_trajectory(Project(tmp_path / "a").traj_path(i))
        np.testing.assert_allclose(t.states[0], mod.wide_pendulum(np.random.default_rng(t.seed), None))
    one_line_error(cli("-p", tmp_path / "b", *small("pendulum", "--init", f"{rules}:short_init")), 1,
                   "returned 1 values, expected 2", "theta, omega")
    one_line_error(cli("-p", tmp_path / "b", *small("pendulum", "--init", "no_mod_xyz:f")), 1, "failed to import")
    one_line_error(cli("-p", tmp_path / "b", *small("pendulum", "--init", "justaname")), 2, "package.module:fn")
    assert not (tmp_path / "b" / "data").exists()


def test_builtin_trajectory_files_keep_their_format(tmp_path):
    assert cli("-p", tmp_path, *small("pendulum")).exit_code == 0
    with np.load(Project(tmp_path).traj_path(0)) as npz:
        # no terminated_at: the built-ins never end early; segmentation: the masks collect records (mask --method);
        # plate: the background plate (mask --method background)
        assert sorted(npz.files) == sorted(TRAJ_KEYS + ("segmentation", "plate"))
    rec = Project(tmp_path).record("data")
    assert "terminated_early" not in rec["figures"]
    assert {rec["params"][k] for k in ("camera", "init", "success")} == {None}


def test_env_id_success_and_camera_are_the_dataset_identity(tmp_path):
    base = small(GYM, "-c", "zero", "--success", "alive")
    assert cli("-p", tmp_path, *base).exit_code == 0
    for other in (small("gym:InvertedDoublePendulum-v5", "-c", "zero", "--success", "alive"),
                  small(GYM, "-c", "zero", "--success", "upright:hinge"),
                  [*base, "--camera", "-1"]):
        one_line_error(cli("-p", tmp_path, *other), 2, "made with other parameters")
    res = cli("-p", tmp_path, *small("gym:InvertedDoublePendulum-v5", "-c", "zero", "--success", "alive"), "--force")
    assert res.exit_code == 0, res.output
    rec = Project(tmp_path).record("data")
    assert rec["params"]["env"] == "gym:InvertedDoublePendulum-v5"
    assert rec["state_names"] == ["slider", "hinge", "hinge2", "slider_dot", "hinge_dot", "hinge2_dot"]


def test_listing_shows_the_id_forms(tmp_path):
    res = cli("envs")
    assert res.exit_code == 0 and "gym:<id>" in res.output and "dmc:<domain>-<task>" in res.output
    assert "dmc:cartpole-balance" in res.output
    res = cli("envs", "--ids", "dmc")
    assert res.exit_code == 0 and "dmc:cartpole-balance" in res.output.split()
    res = cli("envs", "--ids", "gym")
    assert res.exit_code == 0 and "gym:InvertedDoublePendulum-v5" in res.output.split()
    assert "gym:CartPole-v1" not in res.output.split()
    res = cli("controllers", "--env", GYM)
    assert res.exit_code == 0 and "random" in res.output and "zero" in res.output


def test_states_import_renders_through_an_id_env(tmp_path):
    """`vmorals import --format states --env dmc:...` renders qpos/qvel rows with the env's renderer."""
    src = tmp_path / "src"
    src.mkdir()
    for i, angle in enumerate((0.05, 0.6)):
        rows = np.array([[0.0, angle * (1 - k / 5), 0.0, 0.0] for k in range(6)])
        np.savetxt(src / f"run{i}.csv", rows, delimiter=",")
    (src / "labels.csv").write_text("name,label\nrun0,1\nrun1,0\n")
    res = cli("-p", tmp_path / "p", "import", src, "--format", "states", "--env", DMC, "--size", 16)
    assert res.exit_code == 0, res.output
    rec = Project(tmp_path / "p").record("data")
    assert rec["state_names"] == ["slider", "hinge_1", "slider_dot", "hinge_1_dot"]
    t = load_trajectory(Project(tmp_path / "p").traj_path(0))
    assert t.frames.shape == (6, 16, 16, 3) and not np.array_equal(t.frames[0], t.frames[-1])


# -------------------------------------------------------------------------------------- the whole pipeline
def _pipeline(tmp_path, collect_args, observations="image"):
    proj = tmp_path / "proj"
    steps = [
        ["collect", *collect_args, "--size", 16, "--no-progress"],
        ["mask", "--size", 16, "--no-progress"] if observations == "image" else None,
        ["train", "--observations", observations, "--epochs", 1, "--history", 2, "--latent-dim", 2, "--width", 4,
         "--hidden", 16, "--batch-size", 16, "--threads", 1, "--preview", 2],
    ]
    model = "vmorals" if observations == "image" else "morals"
    steps += [["graph", "--model", model, "--subdiv", 3, "--steps", 2], ["roa", "--model", model, "--no-plot"],
              ["score", "--model", model]]
    outputs = []
    for args in steps:
        if args is None:
            continue
        res = cli("-p", proj, *args)
        assert res.exit_code == 0, (args, res.output)
        outputs.append(res.output)
    manifest = json.loads((proj / "manifest.json").read_text())["stages"]
    assert {"data", f"train:{model}", f"graph:{model}", f"roa:{model}", f"score:{model}"} <= set(manifest)
    return proj, manifest, outputs


def test_gym_env_through_the_whole_pipeline(tmp_path, rules):
    proj, manifest, out = _pipeline(tmp_path, ["--env", GYM, "-c", "zero", "--success", "alive", "--init",
                                               f"{rules}:wide_gym", "-n", 10, "--steps", 8])
    frac = manifest["data"]["figures"]["success_fraction"]
    assert 0 < frac < 1 and manifest["data"]["params"]["env"] == GYM
    assert "Score of model" in out[-1] and "knn_5" in out[-1]
    assert cli("-p", proj, "status").exit_code == 0


def test_dmc_env_through_the_whole_pipeline_images_and_states(tmp_path, rules):
    collect_args = ["--env", DMC, "-c", "zero", "--success", "upright:hinge_1", "--init", f"{rules}:wide_dmc",
                    "-n", 10, "--steps", 20]
    proj, manifest, out = _pipeline(tmp_path, collect_args)
    assert 0 < manifest["data"]["figures"]["success_fraction"] < 1
    assert "Score of model" in out[-1]
    # MORALS on the true states (qpos, qvel) of the same trajectories
    res = cli("-p", proj, "train", "--observations", "state", "--epochs", 1, "--latent-dim", 2, "--width", 4,
              "--hidden", 16, "--batch-size", 16, "--threads", 1)
    assert res.exit_code == 0, res.output
    for args in (["graph", "--model", "morals", "--subdiv", 3, "--steps", 2], ["roa", "--model", "morals", "--no-plot"],
                 ["score", "--model", "morals"]):
        res = cli("-p", proj, *args)
        assert res.exit_code == 0, (args, res.output)


def test_run_plans_collect_again_when_the_env_id_or_the_success_rule_changes(tmp_path):
    from vmorals_cli.pipeline import plan

    table = {"env": GYM, "controller": "zero", "success": "alive", "n": 3, "steps": 5, "size": 16, "workers": 1}
    res = cli("-p", tmp_path, *small(GYM, "-c", "zero", "--success", "alive"))
    assert res.exit_code == 0, res.output
    proj = Project(tmp_path)

    def collect_skip(**changes):
        return plan(proj, {"collect": {**table, **changes}}, ["collect"], None)[0].skip_reason

    assert collect_skip() == "done with these parameters"
    # another dataset identity is seen: `run` keeps the project's data (and says so), or with force collects again
    for change in ({"env": "gym:InvertedDoublePendulum-v5"}, {"success": "upright:hinge"}, {"camera": "-1"}):
        assert collect_skip(**change).startswith("the project's data were made by `vmorals collect` (env=gym:"), change
        assert collect_skip(**change, force=True) == ""
