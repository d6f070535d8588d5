"""stable-baselines3 policies as controllers (``--controller sb3:...``) and ``vmorals policy train``: real SB3 models,
real MuJoCo. A policy file is untrusted: the crafted-zip tests put a live pickle payload in it and check that our
path runs nothing (while SB3's own ``load`` would)."""

from __future__ import annotations

import base64
import json
import os
import pathlib
import pickle
import zipfile

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli import collect, policy_train
from vmorals_cli.cli.app import app
from vmorals_cli.controllers import sb3
from vmorals_cli.data import load_trajectory
from vmorals_cli.envs.cartpole import CartPoleEnv
from vmorals_cli.envs.pendulum import PendulumEnv
from vmorals_cli.errors import DataError, PluginError
from vmorals_cli.fileio import file_hash
from vmorals_cli.project import Project

runner = CliRunner()
#: The worked example's start distribution (docs/your_env.md): a module a user puts on PYTHONPATH.
EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "inverted_double_pendulum"
IDP = "gym:InvertedDoublePendulum-v5"


def cli(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(res):
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output
    return res.output


def _save(model, path):
    model.save(str(path))
    return path


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory):
    """An untrained SAC MlpPolicy on the pendulum (net_arch [16, 16]), saved by SB3, and the model."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    env = gym.wrappers.TimeLimit(PendulumEnv(), 20)
    model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, buffer_size=100, seed=0, device="cpu")
    return _save(model, tmp_path_factory.mktemp("sac") / "pendulum_sac.zip"), model


class Touch:
    """Unpickling this creates a file: the payload a crafted policy file would carry."""

    def __init__(self, path):
        self.path = pathlib.Path(path)

    def __reduce__(self):
        return pathlib.Path.touch, (self.path,)


def _craft(src, dst, edit):
    """Copy an SB3 zip with its ``data`` JSON changed by ``edit(data)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(raw)
                edit(data)
                raw = json.dumps(data).encode()
            zout.writestr(item, raw)
    return dst


def _payload(marker):
    return {":type:": "<class 'dict'>", ":serialized:": base64.b64encode(pickle.dumps(Touch(marker))).decode()}


def test_sb3_policy_acts_as_the_model_predicts(sac_zip):
    path, model = sac_zip
    env = PendulumEnv(render_mode="rgb_array", size=16)
    ctrl = collect.make_controller(f"sb3:{path}", "pendulum", env, {})
    assert not ctrl.uses_frames and ctrl.spec.algo == "sac" and ctrl.spec.policy_kwargs["net_arch"] == [16, 16]
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        expected, _ = model.predict(obs.astype(np.float32), deterministic=True)
        np.testing.assert_allclose(ctrl.act(obs, None), expected, rtol=1e-6)


@pytest.mark.parametrize("algo", ["PPO", "A2C", "TD3", "DDPG"])
def test_every_algorithm_rebuilds_from_its_zip(tmp_path, algo):
    import gymnasium as gym
    import stable_baselines3

    env = gym.wrappers.TimeLimit(CartPoleEnv(), 20)
    extra = {"n_steps": 16} if algo == "A2C" else {"n_steps": 16, "batch_size": 16} if algo == "PPO" else \
        {"buffer_size": 100}
    model = getattr(stable_baselines3, algo)("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu",
                                             **extra)
    path = _save(model, tmp_path / f"{algo}.zip")
    probe = CartPoleEnv()
    ctrl = collect.make_controller(f"sb3:{path}", "cartpole", probe, {})
    for seed in range(3):
        obs, _ = probe.reset(seed=seed)
        np.testing.assert_allclose(ctrl.act(obs, None), model.predict(obs.astype(np.float32), deterministic=True)[0],
                                   rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("where", ["policy_kwargs", "observation_space", "policy_class", "lr_schedule"])
def test_crafted_pickle_payload_runs_nothing(sac_zip, tmp_path, where):
    path, model = sac_zip
    marker = tmp_path / "pwned"
    crafted = _craft(path, tmp_path / "crafted.zip", lambda d: d.__setitem__(where, _payload(marker)))
    # the payload is live: stable-baselines3's own load runs it
    from stable_baselines3 import SAC

    try:
        SAC.load(crafted, device="cpu")
    except Exception:
        pass
    assert marker.exists()
    marker.unlink()
    env = PendulumEnv()
    try:
        ctrl = collect.make_controller(f"sb3:{crafted}", "pendulum", env, {})
    except (PluginError, DataError) as exc:  # refused, in one line
        assert "\n" not in str(exc) and str(crafted.name) in str(exc)
    else:  # or it works, through the weights alone
        obs, _ = env.reset(seed=0)
        np.testing.assert_allclose(ctrl.act(obs, None), model.predict(obs.astype(np.float32), deterministic=True)[0],
                                   rtol=1e-6)
    assert not marker.exists()
    if where == "policy_class":  # no algorithm named: the option says it, and then it works
        ctrl = collect.make_controller(f"sb3:{crafted}", "pendulum", env, {"algo": "sac", "net_arch": [16, 16]})
        assert ctrl.spec.algo == "sac"
        assert not marker.exists()


def test_crafted_zip_through_the_cli_is_one_line(sac_zip, tmp_path):
    path, _ = sac_zip
    marker = tmp_path / "pwned"
    crafted = _craft(path, tmp_path / "crafted.zip", lambda d: d.__setitem__("policy_class", _payload(marker)))
    res = cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{crafted}", "-n", "1", "--steps", "2",
              "--size", "16", "--no-progress")
    assert "algo=" in one_line_error(res)
    assert not marker.exists()


def test_pickled_policy_kwargs_with_a_custom_class_is_refused(sac_zip, tmp_path):
    path, _ = sac_zip
    kwargs = {":type:": "<class 'dict'>", ":serialized:": "AAAA", "net_arch": [16, 16],
              "features_extractor_class": "<class 'mypkg.Extractor'>"}
    crafted = _craft(path, tmp_path / "c.zip", lambda d: d.__setitem__("policy_kwargs", kwargs))
    with pytest.raises(PluginError, match="features_extractor_class.*pickled.*policy train"):
        sb3.read_spec(crafted)
    # an activation named by its torch.nn class is read by name
    kwargs = {":type:": "<class 'dict'>", ":serialized:": "AAAA", "net_arch": [16, 16],
              "activation_fn": "<class 'torch.nn.modules.activation.ReLU'>"}
    crafted = _craft(path, tmp_path / "d.zip", lambda d: d.__setitem__("policy_kwargs", kwargs))
    assert sb3.read_spec(crafted).policy_kwargs["activation_fn"] == {"torch.nn": "ReLU"}


def test_network_sizes_from_the_file_are_bounded(sac_zip, tmp_path):
    path, _ = sac_zip
    crafted = _craft(path, tmp_path / "big.zip", lambda d: d.__setitem__("policy_kwargs", {"net_arch": [10 ** 7] * 2}))
    with pytest.raises(PluginError, match="does not build"):
        sb3.read_spec(crafted)


def test_not_an_sb3_model_is_one_line(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip at all")
    res = cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{bad}", "-n", "1", "--no-progress")
    assert "not a stable-baselines3 model" in one_line_error(res)
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("hello.txt", "hi")
    assert "not a stable-baselines3 model" in one_line_error(
        cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{bad}", "-n", "1", "--no-progress"))
    assert "not found" in one_line_error(
        cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{tmp_path}/nope.zip", "-n", "1", "--no-progress"))


def test_space_mismatch_is_one_line(sac_zip, tmp_path):
    path, _ = sac_zip
    res = cli("-p", tmp_path / "p", "collect", "--env", "cartpole", "--controller", f"sb3:{path}", "-n", "1",
              "--no-progress")
    assert "shape (2,)" in one_line_error(res) and "(4,)" in res.output
    # same shapes, other action bounds
    import gymnasium as gym
    from stable_baselines3 import TD3

    class Wide(gym.ActionWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.action_space = gym.spaces.Box(-3.0, 3.0, shape=(1,), dtype=np.float32)

        def action(self, a):
            return a / 3.0

    other = _save(TD3("MlpPolicy", Wide(CartPoleEnv()), buffer_size=100, device="cpu"), tmp_path / "wide.zip")
    with pytest.raises(PluginError, match="trained on another env"):
        collect.make_controller(f"sb3:{other}", "cartpole", CartPoleEnv(), {})


def test_image_policy_is_fed_the_frame(tmp_path):
    import gymnasium as gym
    from stable_baselines3 import PPO

    from vmorals_cli.envs.rewards import FrameObservation

    env = FrameObservation(gym.wrappers.TimeLimit(PendulumEnv(render_mode="rgb_array", size=36), 10))
    model = PPO("CnnPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")
    path = _save(model, tmp_path / "cnn.zip")
    probe = PendulumEnv(render_mode="rgb_array", size=36)
    ctrl = collect.make_controller(f"sb3:{path}", "pendulum", probe, {"algo": "ppo"})
    assert ctrl.uses_frames and ctrl.spec.frame_stack == 1
    probe.reset(seed=3)
    frame = probe.render()
    np.testing.assert_allclose(ctrl.act(probe.get_state(), frame), model.predict(frame, deterministic=True)[0],
                               rtol=1e-5)
    res = cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{path}", "-n", "1", "--size", "32",
              "--no-progress")
    assert "--size 36" in one_line_error(res)
    res = cli("-p", tmp_path / "p", "collect", "--controller", f"sb3:{path}", "-n", "2", "--steps", "3", "--size",
              "36", "--no-progress")
    assert res.exit_code == 0, res.output


def test_frame_policy_trained_here_sees_stacked_frames(tmp_path):
    proj = Project(tmp_path / "p")
    cfg = policy_train.PolicyTrainConfig(env="pendulum", algo="ppo", timesteps=16, observations="frames", size=36,
                                         frame_stack=2, steps=5, eval_episodes=1)
    rec = policy_train.run(proj, cfg)
    zip_path = proj.path("policy", "pendulum_ppo_frames")
    assert rec["figures"]["timesteps"] >= 16 and zip_path.is_file()
    from stable_baselines3 import PPO

    model = PPO.load(zip_path, device="cpu")  # our own file, in a test: SB3's load as the reference
    env = PendulumEnv(render_mode="rgb_array", size=36)
    ctrl = sb3.SB3Controller(env, zip_path)
    assert ctrl.uses_frames and ctrl.spec.frame_stack == 2 and ctrl.spec.source == "sidecar"
    obs, _ = env.reset(seed=0)
    ctrl.reset(obs)
    f0 = env.render()
    stacked = np.concatenate([np.zeros_like(f0), f0], axis=-1)
    np.testing.assert_allclose(ctrl.act(obs, f0), model.predict(stacked, deterministic=True)[0], rtol=1e-5)
    obs, *_ = env.step(np.zeros(1, np.float32))
    f1 = env.render()
    np.testing.assert_allclose(ctrl.act(obs, f1), model.predict(np.concatenate([f0, f1], axis=-1),
                                                                deterministic=True)[0], rtol=1e-5)


def test_obs_norm_arrays(sac_zip, tmp_path):
    path, model = sac_zip
    mean, var = np.array([0.1, -0.5]), np.array([0.25, 4.0])
    np.savez(tmp_path / "norm.npz", mean=mean, var=var)
    env = PendulumEnv()
    ctrl = collect.make_controller(f"sb3:{path}", "pendulum", env, {"obs_norm": str(tmp_path / "norm.npz")})
    obs, _ = env.reset(seed=1)
    normed = ((obs - mean) / np.sqrt(var + 1e-8)).astype(np.float32)
    np.testing.assert_allclose(ctrl.act(obs, None), model.predict(normed, deterministic=True)[0], rtol=1e-5)
    np.savez(tmp_path / "pickled.npz", mean=np.array([{"a": 1}], dtype=object), var=var)
    with pytest.raises(DataError, match="pickles are not read"):
        collect.make_controller(f"sb3:{path}", "pendulum", env, {"obs_norm": str(tmp_path / "pickled.npz")})
    with pytest.raises(DataError, match="shape"):
        np.savez(tmp_path / "short.npz", mean=mean[:1], var=var[:1])
        collect.make_controller(f"sb3:{path}", "pendulum", env, {"obs_norm": str(tmp_path / "short.npz")})


def test_train_collect_and_a_changed_policy_marks_the_data_stale(tmp_path):
    proj = Project(tmp_path / "p")
    cfg = policy_train.PolicyTrainConfig(env="pendulum", algo="sac", timesteps=200, eval_episodes=3, steps=20,
                                         checkpoint_every=100)
    rec = policy_train.run(proj, cfg)
    zip_path = proj.path("policy", "pendulum_sac")
    assert rec["figures"]["timesteps"] == 200 and 0 <= rec["figures"]["success_rate"] <= 1
    assert proj.record("policy:pendulum_sac")["figures"]["policy_sha256"] == file_hash(zip_path)
    side = json.loads(proj.path("policy_sidecar", "pendulum_sac").read_text())
    assert side["algo"] == "sac" and side["sha256"] == file_hash(zip_path) and side["observation_space"]["shape"] == [2]

    res = cli("-p", proj.root, "collect", "--controller", f"sb3:{zip_path}", "-n", "3", "--steps", "8", "--size",
              "16", "--no-progress")
    assert res.exit_code == 0, res.output
    data = proj.record("data")
    assert data["params"]["controller_files"][str(zip_path)] == file_hash(zip_path)
    assert data["sources"]["policies/pendulum_sac.zip"] == file_hash(zip_path)  # inside the project: relative
    ctrl = sb3.SB3Controller(PendulumEnv(), zip_path)
    t = load_trajectory(proj.traj_path(0))
    np.testing.assert_allclose(t.actions[0], ctrl.act(t.states[0], None), rtol=1e-5)
    assert proj.state_of("data") == "done"
    rec = policy_train.run(proj, cfg)  # the same command again: nothing to train, the policy file is kept
    assert rec["figures"]["trained_now"] == 0 and rec["figures"]["policy_sha256"] == file_hash(zip_path)
    assert proj.state_of("data") == "done"

    # more timesteps: continues from the checkpoint, and the new policy marks the data stale
    rec = policy_train.run(proj, policy_train.PolicyTrainConfig(**{**cfg.__dict__, "timesteps": 260}))
    assert rec["figures"]["resumed_from"] == 200 and rec["figures"]["trained_now"] == 60
    assert proj.state_of("data") == "stale"
    row = next(r for r in proj.status() if r["stage"] == "data")
    assert row["state"] == "stale" and "changed since" in row["problems"][0]
    res = cli("-p", proj.root, "collect", "--controller", f"sb3:{zip_path}", "-n", "3", "--steps", "8", "--size",
              "16", "--no-progress")
    assert "other parameters" in one_line_error(res)
    res = cli("-p", proj.root, "collect", "--controller", f"sb3:{zip_path}", "-n", "3", "--steps", "8", "--size",
              "16", "--no-progress", "--force")
    assert res.exit_code == 0, res.output
    assert proj.state_of("data") == "done"


def test_policy_train_cli_and_bad_input(tmp_path):
    res = cli("-p", tmp_path, "policy", "train", "--env", "cartpole", "--algo", "td3", "--timesteps", "120",
              "--eval-episodes", "2", "--steps", "10", "--no-progress")
    assert res.exit_code == 0, res.output
    zip_path = Project(tmp_path).path("policy", "cartpole_td3")
    assert "success rate" in res.output and f"--controller sb3:{zip_path}\n" in res.output
    assert "policy:cartpole_td3" in Project(tmp_path).load_manifest()["stages"]
    res = cli("-p", tmp_path, "policy", "train", "--env", "cartpole", "--algo", "td3", "--timesteps", "130",
              "--steps", "12", "--no-progress")
    assert "other parameters (steps=10)" in one_line_error(res)
    assert "--algo must be one of" in one_line_error(cli("-p", tmp_path, "policy", "train", "--algo", "dqn"))
    assert "--observations" in one_line_error(cli("-p", tmp_path, "policy", "train", "--observations", "pixels"))


def test_policy_train_on_a_gym_env_with_init_and_success(tmp_path, monkeypatch):
    """`policy train --env gym:... --init --success`: training episodes start from --init, and the success rate is
    that of a collect with the same seed, init, success and policy (the evaluation is collect's own rollout)."""
    monkeypatch.syspath_prepend(str(EXAMPLE))
    import idp_starts

    res = cli("-p", tmp_path, "policy", "train", "--env", IDP, "--timesteps", "50", "--no-progress")
    assert "has no built-in success: pass --success" in one_line_error(res)
    spec = ("--env", IDP, "--init", "idp_starts:wide", "--success", "alive")
    res = cli("-p", tmp_path, "policy", "train", *spec, "--algo", "sac", "--timesteps", "120", "--eval-episodes",
              "6", "--steps", "15", "--no-progress")
    assert res.exit_code == 0, res.output
    assert "--init idp_starts:wide --success alive" in res.output  # the next command keeps them
    proj = Project(tmp_path)
    name = "gym_InvertedDoublePendulum-v5_sac"
    rate = proj.record(f"policy:{name}")["figures"]["success_rate"]
    zip_path = proj.path("policy", name)
    res = cli("-p", tmp_path / "c", "collect", *spec, "--controller", f"sb3:{zip_path}", "-n", "6", "--steps", "15",
              "--size", "32", "--no-segmentation", "--no-progress")
    assert res.exit_code == 0, res.output
    labels = [load_trajectory(Project(tmp_path / "c").traj_path(i)).label for i in range(6)]
    assert rate == pytest.approx(np.mean(labels))

    cfg = policy_train.PolicyTrainConfig(env=IDP, init="idp_starts:wide", success="alive", steps=15).resolved()
    starts = []
    for _ in range(2):  # the same seed, the same sequence of training starts
        env = policy_train.make_train_env(cfg)
        starts.append([(env.reset(), env.unwrapped.get_state())[1] for _ in range(3)])
        env.close()
    np.testing.assert_array_equal(starts[0], starts[1])
    first = np.asarray(starts[0])
    assert np.all(np.abs(first) <= np.asarray(idp_starts.WIDE)) and len({tuple(s) for s in first}) == 3
    assert np.any(np.abs(first[:, 1]) > 0.1)  # wider than the env's own reset (+-0.1)


def test_the_worked_example_ships_a_policy_read_as_weights_only(tmp_path, monkeypatch):
    """examples/inverted_double_pendulum: the shipped policy is the one its sidecar names (sha256), loads through
    the weights-only path and acts inside the action space; its preset file resolves (from the repository root)."""
    zip_path = EXAMPLE / "idp_sac.zip"
    side = json.loads((EXAMPLE / "idp_sac.vmorals.json").read_text())
    assert side["sha256"] == file_hash(zip_path) and side["env"] == IDP and side["algo"] == "sac"
    env = collect.make_env(IDP, 32)
    try:
        ctrl = sb3.SB3Controller(env, zip_path)
        obs, _ = env.reset(seed=0)
        a = ctrl.act(np.asarray(obs), None)
        assert a.shape == (1,) and -1 <= a[0] <= 1
    finally:
        env.close()
    monkeypatch.chdir(EXAMPLE.parents[1])
    monkeypatch.syspath_prepend(str(EXAMPLE))
    res = cli("-p", tmp_path, "run", "--preset", str(EXAMPLE.relative_to(EXAMPLE.parents[1]) / "idp.toml"), "--dry-run")
    assert res.exit_code == 0 and "idp_starts:wide" in res.output, res.output


def test_policy_train_net_arch_makes_a_smaller_policy_that_loads(tmp_path):
    """`policy train --net-arch 16,16`: the networks have those layers (the sidecar says so), the file is smaller
    than SB3's default one, and the sb3: controller rebuilds it (the evaluation ran through it); a bad value is one
    line; the layers are one of the checkpoint's parameters."""
    common = ("--env", "pendulum", "--algo", "sac", "--timesteps", "120", "--eval-episodes", "2", "--steps", "10",
              "--no-progress")
    res = cli("-p", tmp_path, "policy", "train", *common, "--net-arch", "16,16", "--name", "small")
    assert res.exit_code == 0, res.output
    res = cli("-p", tmp_path, "policy", "train", *common, "--name", "default")
    assert res.exit_code == 0, res.output
    proj = Project(tmp_path)
    side = json.loads(proj.path("policy_sidecar", "small").read_text())
    assert side["policy_kwargs"]["net_arch"] == [16, 16]
    assert proj.path("policy", "small").stat().st_size * 5 < proj.path("policy", "default").stat().st_size
    ctrl = sb3.SB3Controller(PendulumEnv(), proj.path("policy", "small"))
    assert ctrl.act(np.zeros(2), None).shape == (1,)
    res = cli("-p", tmp_path, "policy", "train", *common, "--net-arch", "32", "--name", "small")
    assert "other parameters (net_arch='16,16')" in one_line_error(res)
    for bad in ("0,4", "a,b", ""):
        assert "--net-arch" in one_line_error(cli("-p", tmp_path, "policy", "train", *common, "--net-arch", bad))


def test_policy_train_checks_success_first_and_refuses_a_tampered_checkpoint(tmp_path, monkeypatch):
    """Issue 35, item 6: a --success that fails stops `policy train` before any training or file; a checkpoint
    whose policy.pth is a pickle, or whose count of steps is absurd, is one line on resume."""
    (tmp_path / "late35.py").write_text("def bad(state):\n    raise ValueError('nope')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    proj = tmp_path / "p"
    base = ["-p", proj, "policy", "train", "--algo", "sac", "--steps", "10", "--checkpoint-every", "50",
            "--no-progress"]
    res = cli(*base, "--timesteps", "100", "--success", "late35:bad", "--eval-episodes", "2")
    assert "late35:bad" in one_line_error(res) and "nope" in one_line_error(res)
    assert not (proj / "policies").exists()
    assert cli(*base, "--timesteps", "100", "--eval-episodes", "0").exit_code == 0
    p = Project(proj)
    ckpt, info = p.path("policy_checkpoint", "pendulum_sac"), p.path("policy_checkpoint_info", "pendulum_sac")
    good_ckpt, good_info = ckpt.read_bytes(), info.read_text()

    meta = json.loads(good_info)
    info.write_text(json.dumps({**meta, "num_timesteps": 10**12}))
    assert "num_timesteps 1000000000000 is not a count" in one_line_error(
        cli(*base, "--timesteps", "150", "--eval-episodes", "0"))
    info.write_text(good_info)

    with zipfile.ZipFile(tmp_path / "bad.zip", "w") as out, zipfile.ZipFile(ckpt) as src:
        for item in src.infolist():
            data = src.read(item.filename)
            out.writestr(item, pickle.dumps({"x": 1}) if item.filename == "policy.pth" else data)
    ckpt.write_bytes((tmp_path / "bad.zip").read_bytes())
    assert "does not load into a sac policy" in one_line_error(cli(*base, "--timesteps", "150", "--eval-episodes", "0"))
    assert ckpt.read_bytes() != good_ckpt  # left as it was, for the user to see


def test_policy_train_does_not_resume_across_an_edited_init(tmp_path, monkeypatch):
    """The --init module's source is part of what a policy checkpoint resumes (issue 35, item 11)."""
    monkeypatch.syspath_prepend(str(tmp_path))
    code = "import numpy as np\ndef wide(rng, env):\n    return rng.uniform(-{b}, {b}, size=2)\n"
    (tmp_path / "pstarts35.py").write_text(code.format(b=0.5))
    base = ["-p", tmp_path / "p", "policy", "train", "--algo", "sac", "--steps", "10", "--eval-episodes", "0",
            "--init", "pstarts35:wide", "--checkpoint-every", "50", "--no-progress"]
    assert cli(*base, "--timesteps", "60").exit_code == 0
    (tmp_path / "pstarts35.py").write_text(code.format(b=2.5))
    assert "init_sha256" in one_line_error(cli(*base, "--timesteps", "80"))
