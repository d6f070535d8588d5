"""``vmorals policy train``: train a stable-baselines3 policy on an env, for ``collect --controller sb3:...``.

The env is the registered one (``collect.make_env``) with its shaped reward (``envs.rewards.ShapedReward``; an env
without one keeps its own reward), episodes of ``steps`` control steps (``TimeLimit``; the built-in envs never end
early), observations the state or the rendered frames (``--observations frames``: k frames stacked along the
channels, SB3's ``VecFrameStack``, and the CnnPolicy). Algorithms keep SB3's defaults, except: the replay buffer
holds at most the run's timesteps (frames: 20000), TD3 and DDPG explore with Gaussian action noise of 0.1 x the
action range, PPO's rollout is at most the run's timesteps.

Outputs, in ``policies/`` (project.FILES): ``NAME.zip`` (SB3's own format: ``PPO.load`` etc. read it in your own
scripts), ``NAME.vmorals.json`` (the sidecar: algorithm, policy_kwargs, spaces, frame_stack, the zip's sha256: what
``sb3:`` rebuilds the policy from without unpickling), and the checkpoint ``NAME.checkpoint.zip`` with its
parameters ``NAME.checkpoint.json``, saved every ``--checkpoint-every`` steps and at the end. A rerun with the same
parameters and more ``--timesteps`` continues from the checkpoint: its weights and optimiser states are read with
``set_parameters`` (the .pth members, weights_only) and its torch variables (SAC's entropy coefficient) likewise;
the replay buffer is not kept (SB3 saves it as a pickle), so an off-policy run refills it for ``learning_starts``
steps first. The record ``policy:NAME`` holds the success rate of ``--eval-episodes`` episodes from the env's own
initial distribution (the starts of ``collect --seed SEED``), run through the ``sb3:`` controller that collect uses,
and ``success_held``, the share of those successes that stay in the goal (success.py, "held successes"; a note when
it is low).
"""

from __future__ import annotations

import dataclasses
import io
import json
import time
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import callbacks as _callbacks
from . import registry
from .callbacks import Callbacks
from .collect import check_init_success, initial_state, load_init, make_env, rollout, trajectory_seed
from .config import check_range, option
from .controllers import sb3
from .errors import DataError, UsageError
from .fileio import atomic_write_bytes, atomic_write_json, file_hash, read_json
from .success import held_warning
from .project import Project

__all__ = ["PolicyTrainConfig", "run", "make_train_env", "build_model", "evaluate", "ARCH_FIELDS"]

ALGOS = ("sac", "td3", "ddpg", "ppo")
OBSERVATIONS = ("state", "frames")
#: A checkpoint is continued only when these match the run's parameters (else refused without --force); size and
#: frame_stack only for frames.
ARCH_FIELDS = ("env", "algo", "observations", "size", "steps", "frame_stack", "seed", "init", "net_arch")


def _arch(cfg: PolicyTrainConfig) -> dict[str, Any]:
    frames_only = () if cfg.observations == "frames" else ("size", "frame_stack")
    arch = {k: getattr(cfg, k) for k in ARCH_FIELDS if k not in frames_only}
    init_source = registry.spec_source(cfg.init)
    if init_source is not None:  # the training starts come from this code: an edit is another training
        arch["init_sha256"] = file_hash(init_source)
    return arch


#: The most environment steps a policy trains for (--timesteps, and a checkpoint's count).
MAX_TIMESTEPS = 100_000_000


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 30 else text[:27] + "..."


@dataclass
class PolicyTrainConfig:
    env: str = option("pendulum", "Environment name (see `vmorals envs`) or package.module:Class.", "--env", "-e")
    algo: str = option("sac", "stable-baselines3 algorithm: sac, td3, ddpg or ppo.", "--algo")
    timesteps: int = option(20000, "Environment steps to train for in all (a rerun with more continues from the "
                            "checkpoint).", "--timesteps")
    observations: str = option("state", "What the policy sees: state (the env's state vector) or frames (the "
                               "rendered image, --size px, --frame-stack frames).", "--observations")
    size: int = option(64, "Frame size in pixels (frames only; collect with the same --size).", "--size")
    frame_stack: int = option(3, "Frames stacked along the channels (frames only).", "--frame-stack")
    net_arch: str | None = option(None, "Hidden layer sizes of the policy and value networks, comma-separated (e.g. "
                                  "64,64): smaller networks make smaller policy files.", "--net-arch",
                                  show_default="SB3's default for the algorithm")
    steps: int | None = option(None, "Control steps per training episode.", "--steps", show_default="the env's default")
    name: str = option("", "Policy name: policies/NAME.zip.", "--name", show_default="ENV_ALGO (+ _frames)")
    seed: int = option(0, "Seed of the training (SB3's seed) and of the evaluation's starts.", "--seed")
    init: str | None = option(None, "Initial states of the training and evaluation episodes from package.module:fn, "
                              "as collect --init (fn(rng, env) -> state).", "--init", show_default="the env's own reset")
    success: str | None = option(None, "How the evaluation labels an episode, as collect --success (alive, "
                                 "upright:<joint>[:<tol>], package.module:fn). Required for gym:/dmc: envs when "
                                 "--eval-episodes > 0.", "--success", show_default="the env's own is_success")
    eval_episodes: int = option(50, "Episodes of the final evaluation (success rate; 0 = none).", "--eval-episodes")
    checkpoint_every: int = option(5000, "Save the checkpoint every this many steps.", "--checkpoint-every")
    threads: int = option(1, "CPU threads for torch (SB3's small networks run fastest on 1).", "--threads")
    force: bool = option(False, "Start again when the checkpoint was made with other parameters (otherwise "
                         "refused).", "--force")

    def check(self) -> None:
        """One-line UsageErrors for bad values; changes nothing."""
        if self.algo not in ALGOS:
            raise UsageError(f"--algo must be one of {', '.join(ALGOS)}, got {self.algo!r}")
        if self.observations not in OBSERVATIONS:
            raise UsageError(f"--observations must be state or frames, got {self.observations!r}")
        check_range(self, "timesteps", 1, MAX_TIMESTEPS)
        check_range(self, "size", 36, 256, "SB3's CNN needs frames of 36 px or more")
        check_range(self, "frame_stack", 1, 16)
        check_range(self, "steps", 1, 100_000)
        check_range(self, "seed", 0, None)
        check_range(self, "eval_episodes", 0, 100_000)
        check_range(self, "checkpoint_every", 1, None)
        check_range(self, "threads", 1, 256)
        self.layers()
        check_init_success(self.env, self.init, self.success, need_success=self.eval_episodes > 0)
        if self.name:
            Project(".").path("policy", self.name)  # a name the project layout accepts (one-line UsageError)
        self.resolved()

    def layers(self) -> list[int] | None:
        """``--net-arch`` as a list of layer sizes (None = SB3's default); a bad value is a one-line UsageError."""
        if self.net_arch is None:
            return None
        try:
            sizes = [int(p) for p in str(self.net_arch).split(",")]
        except ValueError:
            sizes = []
        if not sizes or len(sizes) > 8 or not all(1 <= n <= 4096 for n in sizes):
            raise UsageError(f"--net-arch {self.net_arch!r} must be 1 to 8 comma-separated layer sizes of 1..4096, "
                             "e.g. 64,64")
        return sizes

    def resolved(self) -> PolicyTrainConfig:
        """A copy with the defaults filled in: the name (ENV_ALGO, _frames for frames) and the env's steps."""
        cls = registry.load(registry.ENV_GROUP, self.env)
        steps = self.steps if self.steps is not None else int(getattr(cls, "default_steps", 100))
        base = self.env.replace(":", "_").replace(".", "_")
        name = self.name or f"{base}_{self.algo}" + ("_frames" if self.observations == "frames" else "")
        return dataclasses.replace(self, steps=steps, name=name)


def make_train_env(cfg: PolicyTrainConfig, shaped: bool = True) -> Any:
    """The training env: the registered env, its shaped reward (when it has one), episodes of ``cfg.steps``, and
    for frames the rendered frame as observation."""
    import gymnasium as gym

    from .envs.rewards import FrameObservation, InitialStates, ShapedReward, shaped_reward_of

    env = make_env(cfg.env, cfg.size)
    if cfg.init:
        init, base = load_init(cfg.init), env
        env = InitialStates(env, lambda seed: initial_state(base, init, cfg.init, seed), cfg.seed)
    if shaped and shaped_reward_of(env) is not None:
        env = ShapedReward(env)
    env = gym.wrappers.TimeLimit(env, max_episode_steps=int(cfg.steps))
    if cfg.observations == "frames":
        env = FrameObservation(env)
    return env


def _vec_env(cfg: PolicyTrainConfig, env: Any) -> Any:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    venv = DummyVecEnv([lambda: Monitor(env)])
    if cfg.observations == "frames" and cfg.frame_stack > 1:
        venv = VecFrameStack(venv, n_stack=cfg.frame_stack, channels_order="last")
    return venv


def build_model(cfg: PolicyTrainConfig, env: Any) -> Any:
    """The SB3 algorithm on ``env`` (a gymnasium env or a VecEnv), with the settings the module docstring lists."""
    import stable_baselines3

    cls = getattr(stable_baselines3, sb3.ALGOS[cfg.algo])
    policy = "CnnPolicy" if cfg.observations == "frames" else "MlpPolicy"
    kwargs: dict[str, Any] = {"seed": cfg.seed, "device": "cpu", "verbose": 0}
    if cfg.layers() is not None:
        kwargs["policy_kwargs"] = {"net_arch": cfg.layers()}
    if cfg.algo == "ppo":
        n_steps = int(min(2048, max(16, cfg.timesteps)))
        kwargs.update(n_steps=n_steps, batch_size=min(64, n_steps))
    else:
        cap = 20_000 if cfg.observations == "frames" else 1_000_000
        kwargs.update(buffer_size=int(min(cap, max(cfg.timesteps, 1000))))
    if cfg.algo in ("td3", "ddpg"):
        from stable_baselines3.common.noise import NormalActionNoise

        space = env.action_space
        m = int(np.prod(space.shape))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(m), 0.1 * (space.high - space.low).reshape(-1) / 2)
    return cls(policy, env, **kwargs)


def _space_desc(space: Any) -> dict[str, Any]:
    low, high = np.asarray(space.low).reshape(-1), np.asarray(space.high).reshape(-1)
    plain = space.dtype != np.uint8 and low.size <= 64
    return {"shape": [int(n) for n in space.shape], "dtype": str(space.dtype),
            "low": [float(v) for v in low] if plain and np.all(np.isfinite(low)) else None,
            "high": [float(v) for v in high] if plain and np.all(np.isfinite(high)) else None}


def _sidecar(cfg: PolicyTrainConfig, model: Any) -> dict[str, Any]:
    return {"algo": cfg.algo, "policy_kwargs": json.loads(json.dumps(model.policy_kwargs)),
            "observation_space": _space_desc(model.observation_space), "action_space": _space_desc(model.action_space),
            "frame_stack": cfg.frame_stack if cfg.observations == "frames" else 1, "env": cfg.env,
            "observations": cfg.observations, "size": cfg.size, "steps": cfg.steps,
            "num_timesteps": int(model.num_timesteps)}


def _save_zip(model: Any, path: Any) -> None:
    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(path, buf.getvalue())


def _save_checkpoint(project: Project, cfg: PolicyTrainConfig, model: Any) -> None:
    _save_zip(model, project.path("policy_checkpoint", cfg.name))
    info = {"params": _arch(cfg), "num_timesteps": int(model.num_timesteps)}
    atomic_write_json(project.path("policy_checkpoint_info", cfg.name), info)


def _resume(project: Project, cfg: PolicyTrainConfig, model: Any, cb: Callbacks) -> int:
    """Load the checkpoint into ``model`` when its parameters match (weights only); the steps it had done."""
    import torch

    ckpt, info_path = project.path("policy_checkpoint", cfg.name), project.path("policy_checkpoint_info", cfg.name)
    if not (ckpt.is_file() and info_path.is_file()):
        return 0
    info = read_json(info_path, "policy checkpoint parameters")
    mine = _arch(cfg)
    theirs = info.get("params") if isinstance(info, dict) else None
    if not isinstance(theirs, dict) or {k: theirs.get(k) for k in mine} != mine:
        if not cfg.force:
            diff = ", ".join(f"{k}={theirs.get(k)!r}" for k in mine
                             if isinstance(theirs, dict) and theirs.get(k) != mine[k]) or "unreadable"
            raise UsageError(f"{project.relpath(ckpt)} was trained with other parameters ({diff}): use another "
                             "--name, or --force to start again")
        cb.note(f"--force: starting {cfg.name} again (the checkpoint had other parameters)")
        return 0
    done = info.get("num_timesteps")
    if not isinstance(done, int) or isinstance(done, bool) or not 0 <= done <= MAX_TIMESTEPS:
        raise DataError(f"{project.relpath(info_path)}: num_timesteps {_short(done)} is not a count of steps "
                        f"(0 to {MAX_TIMESTEPS:,}): delete the checkpoint files, or --force")
    try:
        model.set_parameters(str(ckpt), exact_match=True, device="cpu")  # only the .pth members, weights_only
        names = model._get_torch_save_params()[1]
        if names:
            with zipfile.ZipFile(ckpt) as zf, zf.open("pytorch_variables.pth") as fh:
                variables = torch.load(fh, map_location="cpu", weights_only=True)
            for name in names:
                obj = model
                for part in name.split("."):
                    obj = getattr(obj, part)
                obj.data.copy_(variables[name].data)
    except Exception as exc:  # a pickle where a .pth belongs (weights_only refuses it), a truncated member, ...
        raise DataError(f"{project.relpath(ckpt)} does not load into a {cfg.algo} policy "
                        f"({type(exc).__name__}): delete the checkpoint files, or --force") from exc
    model.num_timesteps = done
    if hasattr(model, "learning_starts"):
        model.learning_starts = done + model.learning_starts  # the replay buffer starts empty: refill it first
    return done


def _policy_matches(out: Any, model: Any) -> bool:
    """Whether ``out`` is already this model's policy: its sidecar names its sha256 and this many timesteps."""
    side = sb3.sidecar_path(out)
    if not (out.is_file() and side.is_file()):
        return False
    try:
        info = read_json(side, "policy sidecar")
    except DataError:
        return False
    return (isinstance(info, dict) and info.get("sha256") == file_hash(out)
            and info.get("num_timesteps") == int(model.num_timesteps))


def _progress_callback(task: Any, save: Any, checkpoint_every: int, every: int = 200) -> Any:
    """An SB3 callback: advances ``task`` every ``every`` steps (the recent episodes' mean return as its status) and
    calls ``save()`` every ``checkpoint_every`` steps."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.pending, self.last_save = 0, 0

        def _on_training_start(self) -> None:
            self.last_save = self.num_timesteps

        def _on_step(self) -> bool:
            self.pending += self.training_env.num_envs
            if self.pending >= every:
                buf = self.model.ep_info_buffer
                task.advance(self.pending, status=f"return {np.mean([e['r'] for e in buf]):.2f}" if buf else "")
                self.pending = 0
            if self.num_timesteps - self.last_save >= checkpoint_every:
                save()
                self.last_save = self.num_timesteps
            return True

        def _on_training_end(self) -> None:
            if self.pending:
                task.advance(self.pending)
                self.pending = 0

    return Progress()


def evaluate(cfg: PolicyTrainConfig, policy_zip: Any, episodes: int) -> tuple[float, float | None]:
    """Success rate of the saved policy over ``episodes`` trajectories exactly as ``collect --seed SEED`` rolls
    them out (``collect.rollout``: trajectory i's seed ``trajectory_seed(cfg.seed, i)``, ``--init``, ``--success``,
    the early-termination rule), through the ``sb3:`` controller collect builds; and the share of those successes
    that are held (success.held_fraction; None for a trajectory predicate or without a success)."""
    from .success import held_fraction, make_predicate, state_predicate

    env = make_env(cfg.env, cfg.size)
    try:
        ctrl = sb3.SB3Controller(env, policy_zip)
        success = make_predicate(cfg.success, env)
        init = load_init(cfg.init) if cfg.init else None
        runs = [rollout(env, ctrl, "sb3", int(cfg.steps), trajectory_seed(cfg.seed, i), i, success=success,
                        init=init, init_spec=cfg.init or "") for i in range(episodes)]
        held_of = state_predicate(success, env)
        held = None if held_of is None else held_fraction([t.states for t in runs], [t.label for t in runs], held_of,
                                                           int(cfg.steps))
        return (sum(t.label for t in runs) / episodes if episodes else float("nan")), held
    finally:
        env.close()


class _Still:
    """The controller of the evaluation's probe: the middle of the action space at every step."""

    def __init__(self, env: Any) -> None:
        space = env.action_space
        self.action = ((np.asarray(space.low, dtype=np.float64) + np.asarray(space.high, dtype=np.float64)) / 2
                       ).reshape(-1)

    def act(self, obs: Any, frame: Any = None) -> np.ndarray:
        return self.action


def _probe_evaluation(cfg: PolicyTrainConfig) -> None:
    """Roll out the evaluation's first episode with a still controller, so that an --init or --success of the
    user's that fails, or returns what it must not, stops ``policy train`` in one line before any training and
    before any file is written (the evaluation calls them again on every episode)."""
    from .success import make_predicate

    env = make_env(cfg.env, cfg.size)
    try:
        success = make_predicate(cfg.success, env)
        init = load_init(cfg.init) if cfg.init else None
        if init is None and (success is None or not success.user_code):
            return
        rollout(env, _Still(env), "still", int(cfg.steps), trajectory_seed(cfg.seed, 0), 0, success=success,
                init=init, init_spec=cfg.init or "")
    finally:
        env.close()


def run(project: Project, cfg: PolicyTrainConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    """Train (or continue) policy ``cfg.name`` to ``cfg.timesteps`` steps, evaluate it, record ``policy:NAME``."""
    cb = _callbacks.of(callbacks)
    cfg.check()
    cfg = cfg.resolved()
    if cfg.eval_episodes:
        _probe_evaluation(cfg)  # a --success / --init of the user's that fails does so now, not after training
    rec = project.start("policy", cfg.name, params=dataclasses.asdict(cfg) | {"force": False})
    project.policies_dir.mkdir(parents=True, exist_ok=True)
    from .envs.rewards import shaped_reward_of

    import torch

    torch.set_num_threads(cfg.threads)
    env = make_train_env(cfg)
    if shaped_reward_of(env) is None:
        cb.note(f"{cfg.env} has no shaped reward (docs/policies.md): training on its own reward")
    venv = _vec_env(cfg, env)
    try:
        model = build_model(cfg, venv)
        done = _resume(project, cfg, model, cb)
        if done:
            cb.note(f"resuming {cfg.name} from its checkpoint at {done} of {cfg.timesteps} steps")
        t0 = time.perf_counter()
        todo = max(0, cfg.timesteps - done)
        if todo:
            with cb.task(f"policy train {cfg.env}/{cfg.algo}", cfg.timesteps, status="") as task:
                task.advance(done)
                progress = _progress_callback(task, lambda: _save_checkpoint(project, cfg, model),
                                              cfg.checkpoint_every)
                model.learn(todo, callback=progress, reset_num_timesteps=done == 0)
            _save_checkpoint(project, cfg, model)
        elapsed = time.perf_counter() - t0
        rec.timings["learn"] = elapsed
        trained = int(model.num_timesteps) - done
        out = project.path("policy", cfg.name)
        if trained or not _policy_matches(out, model):  # an unchanged policy keeps its file (and its sha256)
            _save_zip(model, out)
            sb3.write_sidecar(out, _sidecar(cfg, model))
    finally:
        venv.close()
    t1 = time.perf_counter()
    rate, held = evaluate(cfg, out, cfg.eval_episodes) if cfg.eval_episodes else (None, None)
    rec.timings["evaluate"] = time.perf_counter() - t1
    warning = held_warning(held, cfg.steps)
    if warning:
        cb.note(f"evaluation: {warning}")
    figures = {  # the first ones are `vmorals status`'s headline
        "success_rate": round(rate, 4) if rate is not None else None,
        "timesteps": int(model.num_timesteps),
        "steps_per_s": round(trained / elapsed, 1) if trained and elapsed > 0 else None,
        "eval_episodes": cfg.eval_episodes,
        "success_held": held,
        "trained_now": trained,
        "resumed_from": done,
        "policy_sha256": file_hash(out),
    }
    outputs = [out, project.path("policy_sidecar", cfg.name), project.path("policy_checkpoint", cfg.name),
               project.path("policy_checkpoint_info", cfg.name)]
    return rec.finish(outputs=[p for p in outputs if p.exists()], figures=figures, command="policy train")
