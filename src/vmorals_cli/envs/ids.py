"""Environments by id: ``gym:<gymnasium id>`` and ``dmc:<domain>-<task>`` (``registry.load`` hands these here).

``env_class(name)`` checks the id (registered; for gym: MuJoCo and able to render rgb_array) and returns a class of
``envs.gym_env.GymEnv`` / ``envs.dmc_env.DmcEnv`` bound to it, built like every env as
``cls(render_mode="rgb_array", size=S, camera=C)``. Every failure is a one-line PluginError; an unknown id gets the
closest registered one ("did you mean").

A gym id is looked up in gymnasium's registry only: the ``module:Env-v0`` form (which makes gymnasium import a
module) is refused, so an id read back from a project file never imports anything that is not registered.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before gymnasium / dm_control import a GL backend

import difflib
import functools

from ..errors import PluginError

__all__ = ["FORMS", "env_class", "gym_mujoco_ids", "dmc_ids"]

#: The id forms, as `vmorals envs` lists them (the prefixes are registry.ENV_ID_PREFIXES).
FORMS = {
    "gym:<id>": ("a registered gymnasium MuJoCo env", "gym:InvertedDoublePendulum-v5"),
    "dmc:<domain>-<task>": ("a dm_control suite task", "dmc:cartpole-balance"),
}


def _suggest(what: str, name: str, known: list[str], prefix: str, listing: str) -> PluginError:
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    if not close:  # ids differ mostly in case and version: compare case-insensitively too
        lowered = {k.lower(): k for k in known}
        close = [lowered[c] for c in difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.5)]
    hint = f" Did you mean '{prefix}{close[0]}'?" if close else ""
    return PluginError(f"unknown {what} {name!r}.{hint} (`vmorals envs --ids {listing}` lists them)")


@functools.lru_cache(maxsize=None)
def env_class(name: str) -> type:
    """The adapter class for ``gym:<id>`` or ``dmc:<domain>-<task>`` (one-line PluginError when it is not usable)."""
    kind, _, ident = name.partition(":")
    if kind == "gym":
        return _gym_class(name, ident)
    if kind == "dmc":
        return _dmc_class(name, ident)
    raise PluginError(f"{name!r} is not an env id: ids look like {' or '.join(v[1] for v in FORMS.values())}")


# ------------------------------------------------------------------------------------------------------ gym
def gym_mujoco_ids() -> list[str]:
    """The registered gymnasium ids of MuJoCo envs that run on the mujoco bindings (v4 and later of gymnasium's own;
    a plugin's MuJoCo env works by id too, it is only not listed)."""
    import gymnasium as gym

    return sorted(k for k, spec in gym.registry.items()
                  if isinstance(spec.entry_point, str) and spec.entry_point.startswith("gymnasium.envs.mujoco."))


def _gym_class(name: str, ident: str) -> type:
    if not ident or ":" in ident:
        raise PluginError(f"{name!r}: give a registered gymnasium id, e.g. gym:InvertedDoublePendulum-v5 (the "
                          "module:Env form is not supported: register your env with gymnasium in your package)")
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    if ident not in gym.registry:
        raise _suggest("gymnasium env id", ident, list(gym.registry), "gym:", "gym")
    spec = gym.registry[ident]
    creator = spec.entry_point
    if isinstance(creator, str):
        try:
            creator = load_env_creator(creator)
        except Exception as exc:
            raise PluginError(f"{name}: its entry point {spec.entry_point!r} failed to import: "
                              f"{type(exc).__name__}: {exc}".splitlines()[0]) from exc
    from .gym_env import GymEnv, no_rgb_message, not_mujoco_message

    if isinstance(creator, type):
        modes = (getattr(creator, "metadata", None) or {}).get("render_modes") or []
        if "rgb_array" not in modes:
            raise PluginError(no_rgb_message(name, modes))
        try:
            from gymnasium.envs.mujoco import MujocoEnv
        except ImportError as exc:  # gymnasium's MuJoCo support needs imageio (the gymnasium[mujoco] extra)
            raise PluginError(f"gymnasium's MuJoCo envs do not import ({exc}): pip install 'gymnasium[mujoco]'") from exc
        if not issubclass(creator, MujocoEnv):
            raise PluginError(not_mujoco_message(name))
    # an entry point that is a function (not a class) is checked when the env is built (GymEnv.__init__)
    return type(f"Gym_{ident}", (GymEnv,), {"env_id": ident, "env_name": name, "__module__": GymEnv.__module__})


# ------------------------------------------------------------------------------------------------------ dmc
def dmc_ids() -> list[str]:
    """Every dm_control suite task as ``<domain>-<task>``."""
    from dm_control import suite

    return sorted(f"{d}-{t}" for d, t in suite.ALL_TASKS)


def _dmc_class(name: str, ident: str) -> type:
    domain, dash, task = ident.partition("-")
    known = dmc_ids()
    if not dash or ident not in known:
        raise _suggest("dm_control task", ident, known, "dmc:", "dmc")
    from .dmc_env import DmcEnv

    return type(f"Dmc_{domain}_{task}", (DmcEnv,), {"domain": domain, "task": task, "env_name": name,
                                                   "__module__": DmcEnv.__module__})
