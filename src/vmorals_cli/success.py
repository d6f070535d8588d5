"""Success predicates: what makes a collected trajectory a success (its label), ``collect --success SPEC``.

``SPEC`` is one of

- ``alive``: the env never signalled termination during the trajectory (``terminated_at`` is -1, or None for an
  env that cannot end early);
- ``upright:<joint>`` or ``upright:<joint>:<tol>``: the hinge joint's angle in the final state, wrapped to
  [-pi, pi), is within ``tol`` radians of 0 (default :data:`UPRIGHT_TOL`). ``<joint>`` is a joint name of the env's
  MuJoCo model (or a state name of an angle column, e.g. ``theta`` of the built-in pendulum);
- ``package.module:fn``: a function of yours. It is called once per trajectory, after the rollout, with one
  argument: the final state (a float64 array in the env's ``state_names`` order) — or, if its first parameter is
  named ``trajectory``, the whole trajectory as a dict (:func:`trajectory_view`). It must return a bool (Python's or
  numpy's); anything else stops collect with one line.

Without ``--success`` a built-in env labels with its own ``is_success(final state)``; an env by id (gym:/dmc:) has
no success of its own, so collect requires ``--success``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .errors import PluginError, UsageError

__all__ = ["RULES", "UPRIGHT_TOL", "Predicate", "check_spec", "make_predicate", "trajectory_view", "rules_text"]

#: The default tolerance of ``upright:<joint>`` (radians, about 11.5 degrees).
UPRIGHT_TOL = 0.2
#: The built-in rules, as a user names them.
RULES = {
    "alive": "the env never signalled termination",
    "upright:<joint>[:<tol>]": f"the hinge's final angle within tol (default {UPRIGHT_TOL} rad) of 0",
}


def rules_text() -> str:
    return "alive, upright:<joint>[:<tol>], or package.module:fn"


def _is_rule(spec: str) -> bool:
    return spec == "alive" or spec.startswith("upright:")


def check_spec(spec: str | None) -> None:
    """The spec's form (no import, no env): a one-line UsageError for a malformed one."""
    if spec is None:
        return
    if not isinstance(spec, str) or not spec.strip():
        raise UsageError(f"--success must be {rules_text()}, got {spec!r}")
    if spec == "alive":
        return
    if spec.startswith("upright:"):
        _upright_parts(spec)
        return
    module, colon, attr = spec.partition(":")
    if not colon or not module or not attr:
        raise UsageError(f"--success {spec!r} is not a rule or a package.module:fn (rules: alive, "
                         "upright:<joint>[:<tol>])")


def _upright_parts(spec: str) -> tuple[str, float]:
    parts = spec.split(":")
    if len(parts) not in (2, 3) or not parts[1]:
        raise UsageError(f"--success {spec!r} must look like upright:<joint> or upright:<joint>:<tol>")
    tol = UPRIGHT_TOL
    if len(parts) == 3:
        try:
            tol = float(parts[2])
        except ValueError:
            raise UsageError(f"--success {spec!r}: the tolerance {parts[2]!r} is not a number (radians)") from None
        if not 0 < tol <= np.pi:
            raise UsageError(f"--success {spec!r}: the tolerance must be in (0, pi] radians, got {tol}")
    return parts[1], tol


@dataclass(frozen=True)
class Predicate:
    """``predicate(trajectory) -> bool``: the spec as typed, and whether it reads the whole trajectory."""

    spec: str
    fn: Callable[[Any], Any]
    wants_trajectory: bool
    #: A function of the user's (module:fn), not a built-in rule.
    user_code: bool = False

    def __call__(self, trajectory: dict[str, Any]) -> bool:
        return self.check(self.result(trajectory))

    def result(self, trajectory: dict[str, Any]) -> Any:
        """What the function returns, unchecked (an exception inside it is a one-line PluginError)."""
        arg = trajectory if self.wants_trajectory else trajectory["final_state"]
        try:
            return self.fn(arg)
        except Exception as exc:
            raise PluginError(f"success predicate {self.spec!r} failed: {type(exc).__name__}: {exc}".splitlines()[0]) from exc

    def check(self, result: Any) -> bool:
        """``result`` as a bool; anything but a bool (Python's or numpy's) is a one-line PluginError."""
        if not isinstance(result, (bool, np.bool_)):
            raise PluginError(f"success predicate {self.spec!r} returned {_short(result)} ({type(result).__name__}), "
                              "not a bool: it must return True or False")
        return bool(result)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def make_predicate(spec: str | None, env: Any) -> Predicate | None:
    """The predicate for ``spec`` on ``env`` (None: the env's own ``is_success``). Imports a module:fn spec (a failure
    is one line); ``upright:`` checks its joint against the env."""
    if spec is None:
        return None
    check_spec(spec)
    if spec == "alive":
        return Predicate(spec, lambda traj: traj["terminated_at"] is None or traj["terminated_at"] < 0, True)
    if spec.startswith("upright:"):
        joint, tol = _upright_parts(spec)
        column = _hinge_column(env, joint, spec)

        def upright(state: np.ndarray) -> bool:
            angle = (float(state[column]) + np.pi) % (2 * np.pi) - np.pi
            return bool(abs(angle) <= tol)

        return Predicate(spec, upright, False)
    from .registry import load_spec

    fn = load_spec(spec, "success predicate")
    if not callable(fn):
        raise PluginError(f"success predicate {spec!r} is not callable")
    return Predicate(spec, fn, _first_parameter(fn) == "trajectory", user_code=True)


def _first_parameter(fn: Any) -> str | None:
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return None
    return params[0].name if params else None


def _hinge_column(env: Any, joint: str, spec: str) -> int:
    """The state column of the hinge ``joint``: by joint name in the env's MuJoCo model (its qpos address; the state
    is qpos first), else by state name among the angle columns."""
    from .envs.base import env_angle_mask

    angles = env_angle_mask(env)
    names = list(getattr(env, "state_names", ()))
    model = getattr(env, "model", None)
    hinge_joints: list[str] = []
    if model is not None:
        import mujoco

        for j in range(model.njnt):
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                hinge_joints.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}")
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        if j >= 0:
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise PluginError(f"--success {spec}: joint {joint!r} is not a hinge (hinge joints: "
                                  f"{', '.join(hinge_joints) or 'none'})")
            return int(model.jnt_qposadr[j])
    if joint in names and names.index(joint) < len(angles) and angles[names.index(joint)]:
        return names.index(joint)
    angle_names = [n for n, a in zip(names, angles) if a]
    known = sorted(set(hinge_joints) | set(angle_names))
    raise PluginError(f"--success {spec}: no hinge joint {joint!r} in this env (hinges: {', '.join(known) or 'none'})")


def trajectory_view(states: np.ndarray, actions: np.ndarray, frames: np.ndarray, terminated_at: int | None,
                    state_names: tuple[str, ...], seed: int) -> dict[str, Any]:
    """What a ``trajectory`` predicate gets (read-only arrays): ``states`` (T, n) and ``actions`` (T, m) float64,
    ``frames`` uint8 (T, S, S, 3), ``final_state`` (n,), ``terminated_at`` (the index of the state the terminating
    step produced; -1: the env never terminated; None: an env that cannot end early, the built-ins),
    ``state_names``, ``seed`` (of the initial state)."""
    def frozen(a: np.ndarray) -> np.ndarray:
        v = a.view()
        v.flags.writeable = False
        return v

    return {"states": frozen(states), "actions": frozen(actions), "frames": frozen(frames),
            "final_state": frozen(states[-1]), "terminated_at": terminated_at, "state_names": tuple(state_names),
            "seed": int(seed)}
