"""stable-baselines3 policies as controllers: ``--controller sb3:path/model.zip``, read without running code from it.
``sb3:@NAME`` is a policy shipped with vmorals (the ``policies`` package: its file's hash is checked first).

An SB3 ``.zip`` holds ``data`` (JSON; the values that are not JSON are cloudpickled, and ``SB3.load`` unpickles them:
code execution) and ``policy.pth`` (the policy's state dict). This module never unpickles: it reads

- the sidecar ``<model>.vmorals.json`` when there is one (``vmorals policy train`` writes it; its ``sha256`` must be
  the zip's), else the plain-JSON parts of ``data``: ``policy_kwargs`` when it is a plain JSON object (an activation
  function named by its torch.nn class is accepted by name), the algorithm from the policy class's module name
  (``stable_baselines3.sac.policies`` -> sac; the option ``algo`` overrides it), and the observation and action space
  shapes from the descriptions SB3 writes beside their pickles (``_shape``, ``dtype``, ``low``, ``high``);
- ``policy.pth`` with ``torch.load(weights_only=True)``, into a policy class of SB3's own (``SAC.policy_aliases``)
  built here from those values.

What would need unpickling (a custom policy class, a ``policy_kwargs`` holding other classes, a Dict or Discrete
space) is refused in one line. Actions are deterministic (``policy.predict(obs, deterministic=True)``). An image
policy (a uint8 Box of 3 dims) is fed the rendered frame (``uses_frames``), k frames stacked along the channels when
its space has 3k channels (as SB3's ``VecFrameStack``: zeros before the first frame). VecNormalize statistics are
accepted only as arrays: ``obs_norm=FILE.npz`` with ``mean`` and ``var`` (``np.load(allow_pickle=False)``).
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError, PluginError

__all__ = ["SCHEME", "ALGOS", "PolicySpec", "SB3Controller", "factory", "read_spec", "sidecar_path",
           "write_sidecar", "source_files", "policy_path", "load_policy"]

#: The controller name prefix: ``sb3:path/model.zip``.
SCHEME = "sb3:"
#: Algorithm name -> stable_baselines3 class name.
ALGOS = {"ppo": "PPO", "a2c": "A2C", "sac": "SAC", "td3": "TD3", "ddpg": "DDPG"}
#: The policy class's module (read as plain text beside its pickle) -> an algorithm whose policies it builds.
_POLICY_MODULES = {"stable_baselines3.sac.policies": "sac", "stable_baselines3.td3.policies": "td3",
                   "stable_baselines3.common.policies": "ppo"}
#: Keys of policy_kwargs that only matter for training (the optimiser): ignored when rebuilding for inference.
_TRAIN_ONLY_KWARGS = ("optimizer_class", "optimizer_kwargs")
SIDECAR_FORMAT = 1
#: Bounds on what an untrusted file may make vmorals read or allocate.
MAX_MEMBER_BYTES = {"data": 64 << 20, "policy.pth": 2 << 30}
MAX_WIDTH, MAX_LAYERS, MAX_CRITICS = 4096, 32, 10


@dataclass
class PolicySpec:
    """What rebuilding a policy needs, read from a sidecar or the zip's plain JSON."""

    algo: str
    policy_kwargs: dict[str, Any]
    #: {"shape": [...], "dtype": "float32"}; None when the file does not say (the env's space is used)
    observation: dict[str, Any] | None
    #: {"shape": [...], "low": [...] | None, "high": [...] | None}; None when the file does not say
    action: dict[str, Any] | None
    sha256: str
    frame_stack: int = 1
    source: str = "zip"  # "zip" (its data JSON) or "sidecar"
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def image(self) -> bool:
        obs = self.observation or {}
        return len(obs.get("shape") or ()) == 3 and obs.get("dtype") == "uint8"


def sidecar_path(model_zip: str | Path) -> Path:
    """``policies/x.zip`` -> ``policies/x.vmorals.json`` (the name rule of project.FILES' policy_sidecar)."""
    from ..project import FILES

    p = Path(model_zip)
    stem = p.name[:-4] if p.name.endswith(".zip") else p.name
    return p.with_name(FILES["policy_sidecar"][1].format(policy=stem))


def _sha256(path: Path) -> str:
    from ..fileio import file_hash

    return file_hash(path)


def write_sidecar(model_zip: Path, spec: dict[str, Any]) -> Path:
    """Write ``<model>.vmorals.json`` for a zip we saved: algo, policy_kwargs, spaces, frame_stack, the zip's sha256."""
    from ..fileio import atomic_write_json

    out = {"format": SIDECAR_FORMAT, **spec, "sha256": _sha256(model_zip)}
    return atomic_write_json(sidecar_path(model_zip), out)


def _open_zip(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise DataError(f"policy file {path} not found: give the .zip that stable-baselines3's model.save() wrote "
                        "(or train one with `vmorals policy train`)")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise DataError(f"{path} is not a stable-baselines3 model (not a zip file): give the .zip that "
                        "model.save() wrote") from exc
    names = set(zf.namelist())
    if "policy.pth" not in names or "data" not in names:
        zf.close()
        raise DataError(f"{path} is not a stable-baselines3 model (no data / policy.pth inside): give the .zip that "
                        "model.save() wrote")
    for member, limit in MAX_MEMBER_BYTES.items():
        if zf.getinfo(member).file_size > limit:
            zf.close()
            raise DataError(f"{path}: its {member} unpacks to {zf.getinfo(member).file_size} bytes, more than the "
                            f"{limit} vmorals reads: not a policy it drives")
    return zf


def _check_bounds(kwargs: dict[str, Any], path: Path) -> None:
    """Network sizes from an untrusted file are bounded before anything is allocated (MAX_WIDTH per layer, at most
    MAX_LAYERS layers, at most MAX_CRITICS critics)."""
    def widths(v: Any) -> list[Any]:
        if isinstance(v, dict):
            return [w for x in v.values() for w in widths(x)]
        return list(v) if isinstance(v, list) else [v]

    arch = kwargs.get("net_arch")
    sizes = widths(arch) if arch is not None else []
    extractor = kwargs.get("features_extractor_kwargs")
    if isinstance(extractor, dict) and "features_dim" in extractor:
        sizes.append(extractor["features_dim"])
    bad = [w for w in sizes if not (isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_WIDTH)]
    critics = kwargs.get("n_critics", 2)
    if bad or len(sizes) > MAX_LAYERS or not (isinstance(critics, int) and 1 <= critics <= MAX_CRITICS):
        raise PluginError(f"{path}: policy_kwargs {kwargs} ask for a network vmorals does not build (layers of 1.."
                          f"{MAX_WIDTH} units, at most {MAX_LAYERS} of them, 1..{MAX_CRITICS} critics)")


def _fix(what: str) -> str:
    return (f"{what}: vmorals never unpickles a policy file; pass --controller-option algo=sac|td3|ddpg|ppo|a2c "
            "(and net_arch=[...]) to say how to rebuild it, or retrain it with `vmorals policy train`")


def _space_desc(item: Any, name: str, path: Path) -> dict[str, Any] | None:
    """A Box space's plain-JSON description beside its pickle -> {"shape", "dtype", "low", "high"}; None if absent."""
    if item is None:
        return None
    if not isinstance(item, dict):
        raise DataError(f"{path}: {name} is not a space description")
    kind = str(item.get(":type:", ""))
    if kind and "spaces.box.Box" not in kind:
        raise PluginError(f"{path}: the policy's {name} is {kind.strip('<>')}: vmorals drives policies with Box "
                          "(continuous) observations and actions only")
    shape = item.get("_shape")
    if not (isinstance(shape, list) and all(isinstance(n, int) and n > 0 for n in shape)):
        return None
    return {"shape": shape, "dtype": str(item.get("dtype", "")), "low": _numbers(item.get("low")),
            "high": _numbers(item.get("high"))}


def _numbers(text: Any) -> list[float] | None:
    """numpy's printed 1-d array ("[-2. 2.]") -> floats; None for anything else (summarised, nested, missing)."""
    if isinstance(text, list):
        return [float(v) for v in text] if all(isinstance(v, (int, float)) for v in text) else None
    if not isinstance(text, str) or not re.fullmatch(r"\[[-+0-9.eEinf\s]*\]", text.strip()):
        return None
    try:
        return [float(v) for v in text.strip()[1:-1].split()]
    except ValueError:
        return None


def _activation(name: Any) -> str | None:
    """"<class 'torch.nn.modules.activation.ReLU'>" -> "ReLU" (a torch.nn activation named, not unpickled)."""
    m = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(name))
    return m.group(1) if m else None


def _policy_kwargs(item: Any, path: Path) -> dict[str, Any]:
    if item is None:
        return {}
    if not isinstance(item, dict):
        raise DataError(f"{path}: policy_kwargs is not an object")
    if ":serialized:" not in item:
        return {k: v for k, v in item.items() if k not in _TRAIN_ONLY_KWARGS}
    out: dict[str, Any] = {}
    for key, value in item.items():
        if key.startswith(":") or key in _TRAIN_ONLY_KWARGS:
            continue
        if key == "activation_fn" and _activation(value):
            out[key] = {"torch.nn": _activation(value)}
        elif isinstance(value, str) and value.startswith("<"):
            raise PluginError(_fix(f"{path}: policy_kwargs[{key!r}] is a pickled object ({value[:60]})"))
        else:
            out[key] = value
    return out


def _spec_from_zip(zf: zipfile.ZipFile, path: Path, sha: str) -> PolicySpec:
    try:
        data = json.loads(zf.read("data").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path} is not a stable-baselines3 model (its data member is not JSON)") from exc
    if not isinstance(data, dict):
        raise DataError(f"{path} is not a stable-baselines3 model (its data member is not a JSON object)")
    cls = data.get("policy_class")
    module = cls.get("__module__") if isinstance(cls, dict) else None
    algo = _POLICY_MODULES.get(module) if isinstance(module, str) else None
    if module is not None and algo is None:
        raise PluginError(_fix(f"{path}: its policy class comes from {module!r}, not one of stable-baselines3's"))
    if algo is None and "clip_range" in data:
        algo = "ppo"
    return PolicySpec(algo=algo or "", policy_kwargs=_policy_kwargs(data.get("policy_kwargs"), path),
                      observation=_space_desc(data.get("observation_space"), "observation space", path),
                      action=_space_desc(data.get("action_space"), "action space", path), sha256=sha,
                      extra={"num_timesteps": data.get("num_timesteps")})


def _spec_from_sidecar(side: Path, path: Path, sha: str) -> PolicySpec:
    from ..fileio import read_json

    d = read_json(side, "policy sidecar")
    if not isinstance(d, dict) or not isinstance(d.get("algo"), str):
        raise DataError(f"policy sidecar {side} is not one vmorals wrote: delete it (the zip's own JSON is read then)")
    if d.get("sha256") != sha:
        raise DataError(f"policy sidecar {side} was written for another file than {path.name} (sha256 differs): "
                        "delete the sidecar, or retrain with `vmorals policy train`")
    kwargs = d.get("policy_kwargs") or {}
    if not isinstance(kwargs, dict):
        raise DataError(f"policy sidecar {side}: policy_kwargs is not an object: delete the sidecar")
    stack = d.get("frame_stack", 1)
    if not isinstance(stack, int) or isinstance(stack, bool) or not 1 <= stack <= 16:
        raise DataError(f"policy sidecar {side}: frame_stack {stack!r} is not 1..16: delete the sidecar")
    return PolicySpec(algo=d["algo"], policy_kwargs=kwargs, observation=d.get("observation_space"),
                      action=d.get("action_space"), sha256=sha, frame_stack=stack, source="sidecar",
                      extra={k: d[k] for k in ("env", "observations", "size", "num_timesteps") if k in d})


def read_spec(path: str | Path, algo: str = "", net_arch: Any = None) -> PolicySpec:
    """The policy's description: from its sidecar when present, else from the zip's plain JSON; nothing unpickled.
    ``algo`` / ``net_arch`` (controller options) override what the file says."""
    path = Path(path)
    with _open_zip(path) as zf:
        sha = _sha256(path)
        side = sidecar_path(path)
        spec = _spec_from_sidecar(side, path, sha) if side.is_file() else _spec_from_zip(zf, path, sha)
    if algo:
        spec.algo = algo.lower()
    if net_arch is not None:
        spec.policy_kwargs = {**spec.policy_kwargs, "net_arch": net_arch}
    _check_bounds(spec.policy_kwargs, path)
    if not spec.algo:
        raise PluginError(_fix(f"{path} does not say which algorithm made it"))
    if spec.algo not in ALGOS:
        raise PluginError(f"algorithm {spec.algo!r} is not one of {', '.join(ALGOS)} (vmorals drives continuous-action "
                          "policies of these): pass --controller-option algo=NAME")
    if spec.observation and spec.observation.get("shape") and len(spec.observation["shape"]) == 3:
        shape = spec.observation["shape"]
        channels = min(shape[0], shape[-1])
        if channels % 3:
            raise PluginError(f"{path}: the policy sees images with {channels} channels; vmorals renders RGB "
                              "frames (3 channels, or 3k when k frames are stacked)")
        spec.frame_stack = channels // 3
    return spec


def _kwargs_for_build(kwargs: dict[str, Any]) -> dict[str, Any]:
    import torch

    out = dict(kwargs)
    act = out.get("activation_fn")
    if isinstance(act, dict):
        name = act.get("torch.nn")
        cls = getattr(torch.nn, str(name), None)
        if not (isinstance(cls, type) and issubclass(cls, torch.nn.Module)):
            raise PluginError(f"activation_fn {name!r} is not a torch.nn activation")
        out["activation_fn"] = cls
    return out


def _box(desc: dict[str, Any], dtype: Any) -> Any:
    import gymnasium as gym

    shape = tuple(int(n) for n in desc["shape"])
    if np.dtype(dtype) == np.uint8:
        return gym.spaces.Box(0, 255, shape=shape, dtype=np.uint8)
    low, high = desc.get("low"), desc.get("high")
    if low is not None and high is not None and len(low) == len(high) == int(np.prod(shape)):
        return gym.spaces.Box(np.asarray(low, np.float32).reshape(shape), np.asarray(high, np.float32).reshape(shape),
                              dtype=np.float32)
    return gym.spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)


def load_policy(path: str | Path, spec: PolicySpec, observation_space: Any, action_space: Any) -> Any:
    """SB3's own policy class for ``spec`` on these spaces, with ``policy.pth``'s weights (weights_only=True)."""
    import stable_baselines3
    import torch

    cls_name = ALGOS[spec.algo]
    aliases = getattr(stable_baselines3, cls_name).policy_aliases
    kind = "CnnPolicy" if spec.image else "MlpPolicy"
    try:
        policy = aliases[kind](observation_space, action_space, lambda _: 0.0, **_kwargs_for_build(spec.policy_kwargs))
    except PluginError:
        raise
    except Exception as exc:
        raise PluginError(_fix(f"a {cls_name} {kind} cannot be built from {Path(path).name}'s policy_kwargs "
                               f"{spec.policy_kwargs} ({type(exc).__name__}: {exc})".splitlines()[0])) from exc
    with zipfile.ZipFile(path) as zf, zf.open("policy.pth") as fh:
        try:
            state = torch.load(fh, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise DataError(f"{path}: policy.pth does not read as weights ({type(exc).__name__}): it is not a "
                            "stable-baselines3 model, or holds more than tensors".splitlines()[0]) from exc
    try:
        policy.load_state_dict(state)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:200]
        raise PluginError(_fix(f"the weights of {Path(path).name} do not fit a {cls_name} {kind} with policy_kwargs "
                               f"{spec.policy_kwargs} ({first})")) from exc
    policy.set_training_mode(False)
    return policy


def _check_spaces(path: Path, spec: PolicySpec, env: Any) -> tuple[Any, Any]:
    """The policy's spaces, checked against the env's: a mismatch is one line."""
    size = int(getattr(env, "size", 0))
    obs_env = env.observation_space
    if spec.observation is None:
        obs_space = obs_env
    elif spec.image:
        shape = list(spec.observation["shape"])
        hw = shape[1:] if shape[0] == 3 * spec.frame_stack else shape[:2]
        if hw != [size, size]:
            raise PluginError(f"policy {path.name} sees {hw[0]}x{hw[1]} frames but collect renders {size}x{size}: "
                              f"pass --size {hw[0]}" if hw[0] == hw[1] else
                              f"policy {path.name} sees {hw[0]}x{hw[1]} frames; vmorals renders square frames")
        obs_space = _box(spec.observation, np.uint8)
    else:
        shape = tuple(spec.observation["shape"])
        if shape != tuple(obs_env.shape):
            raise PluginError(f"policy {path.name} expects observations of shape {shape}, but the env's state has "
                              f"shape {tuple(obs_env.shape)} ({', '.join(getattr(env, 'state_names', ())) or '?'}): "
                              "it was trained on another env")
        obs_space = _box(spec.observation, np.float32)
    act_env = env.action_space
    if spec.action is not None:
        shape = tuple(spec.action["shape"])
        if shape != tuple(act_env.shape):
            raise PluginError(f"policy {path.name} gives actions of shape {shape}, but the env takes "
                              f"{tuple(act_env.shape)}: it was trained on another env")
        for name in ("low", "high"):
            mine = spec.action.get(name)
            if mine is not None and not np.allclose(mine, np.asarray(getattr(act_env, name)).reshape(-1), atol=1e-6):
                raise PluginError(f"policy {path.name} acts in [{spec.action.get('low')}, {spec.action.get('high')}] "
                                  f"but the env's actions are [{act_env.low.tolist()}, {act_env.high.tolist()}]: "
                                  "it was trained on another env")
    import gymnasium as gym

    act_space = gym.spaces.Box(np.asarray(act_env.low, np.float32), np.asarray(act_env.high, np.float32),
                               dtype=np.float32)
    return obs_space, act_space


def _read_obs_norm(path: str, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            mean, var = np.asarray(z["mean"], np.float64), np.asarray(z["var"], np.float64)
    except FileNotFoundError as exc:
        raise DataError(f"obs_norm file {p} not found") from exc
    except (KeyError, ValueError, OSError) as exc:
        raise DataError(f"obs_norm file {p} must be an .npz with arrays 'mean' and 'var' (VecNormalize's "
                        "obs_rms.mean / obs_rms.var; pickles are not read)") from exc
    if mean.shape != shape or var.shape != shape or not (np.all(np.isfinite(mean)) and np.all(var >= 0)):
        raise DataError(f"obs_norm file {p}: mean and var must be finite arrays of shape {shape} (var >= 0), got "
                        f"{mean.shape} and {var.shape}")
    return mean, var


def policy_path(path: str) -> Path:
    """The zip ``sb3:<path>`` names: ``@NAME`` is a policy shipped with vmorals (policies/, its hashes checked
    first), anything else a path."""
    from .. import policies

    return policies.resolve(path) if policies.is_shipped(path) else Path(path)


def source_files(path: str, options: dict[str, Any]) -> list[Path]:
    """The files an ``sb3:`` controller reads (the policy zip, its sidecar if any, an obs_norm file): their hashes
    are part of the dataset's identity."""
    path = policy_path(path)
    files = [path]
    if sidecar_path(path).is_file():
        files.append(sidecar_path(path))
    if options.get("obs_norm"):
        files.append(Path(str(options["obs_norm"])))
    return files


class SB3Controller:
    """A stable-baselines3 policy as a collect controller (deterministic actions)."""

    def __init__(self, env: Any, path: str | Path, *, algo: str = "", net_arch: Any = None, obs_norm: str = "",
                 clip_obs: float = 10.0):
        self.path = Path(path)
        self.spec = read_spec(self.path, algo=algo, net_arch=net_arch)
        obs_space, act_space = _check_spaces(self.path, self.spec, env)
        self.policy = load_policy(self.path, self.spec, obs_space, act_space)
        self.uses_frames = self.spec.image
        self.low, self.high = act_space.low, act_space.high
        self.norm = None
        if obs_norm:
            if self.uses_frames:
                raise PluginError("obs_norm applies to state observations; this policy sees frames")
            self.norm = (*_read_obs_norm(obs_norm, tuple(obs_space.shape)), float(clip_obs))
        self._stack: np.ndarray | None = None

    def reset(self, state: np.ndarray) -> None:
        self._stack = None

    def observation(self, obs: np.ndarray, frame: np.ndarray | None) -> np.ndarray:
        """What the policy sees: the (normalised) state, or the frame (stacked along the channels)."""
        if self.uses_frames:
            if frame is None:
                raise PluginError("this policy sees frames: collect must pass the rendered frame")
            k = self.spec.frame_stack
            if k == 1:
                return frame
            if self._stack is None:
                self._stack = np.zeros(frame.shape[:2] + (3 * k,), dtype=np.uint8)
            self._stack = np.concatenate([self._stack[..., 3:], frame], axis=-1)
            return self._stack
        x = np.asarray(obs, dtype=np.float32)
        if self.norm is not None:
            mean, var, clip = self.norm
            x = np.clip((x - mean) / np.sqrt(var + 1e-8), -clip, clip).astype(np.float32)
        return x

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        action, _ = self.policy.predict(self.observation(obs, frame), deterministic=True)
        return np.clip(np.asarray(action, dtype=np.float32).reshape(-1), self.low, self.high)


def factory(path: str) -> Any:
    """The controller factory of ``sb3:<path>``: ``factory(env, **options)`` like every controller."""

    def sb3_policy(env: Any, *, algo: str = "", net_arch: Any = None, obs_norm: str = "",
                   clip_obs: float = 10.0) -> SB3Controller:
        return SB3Controller(env, policy_path(path), algo=algo, net_arch=net_arch, obs_norm=obs_norm, clip_obs=clip_obs)

    return sb3_policy
