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

**Held successes.** A predicate of the final state can be true by phase: a controller that swings the system
through the goal over and over is a "success" whenever the last step happens to fall on a pass. Such a label is a
function of the start (a k-NN on the start predicts it) but not an attractor, and the Morse graph then rightly
shows no success attractor. :func:`held_fraction` measures it: the share of the successes that are held, whose
predicate holds on each of the last :func:`held_steps` states (the last :data:`HELD_SHARE` of the trajectory) or
that reached the goal for the first time at the end (a late arrival). A success that met the predicate before, left
and is back for only those last few states is a pass. collect
records it as the figure ``success_held`` and says so in one line when it is under :data:`HELD_WARN`;
``benchmarks/predictability.py`` prints it. A predicate of the whole trajectory (``alive``, or a function whose
first parameter is ``trajectory``) has no such check.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .errors import PluginError, UsageError

__all__ = ["RULES", "UPRIGHT_TOL", "Predicate", "check_spec", "make_predicate", "trajectory_view", "rules_text",
           "HELD_SHARE", "HELD_WARN", "held_steps", "state_predicate", "held_fraction", "held_warning", "phase_hint"]

#: The default tolerance of ``upright:<joint>`` (radians, about 11.5 degrees).
UPRIGHT_TOL = 0.2
#: The share of the last states on which a success's predicate must also hold to count as held.
HELD_SHARE = 0.2
#: collect says so in one line when fewer of the successes than this are held.
HELD_WARN = 0.9
#: The built-in rules, as a user names them.
RULES = {
    "alive": "the env never signalled termination",
    "upright:<joint>[:<tol>]": f"the hinge's final angle within tol (default {UPRIGHT_TOL} rad) of 0",
}


def rules_text() -> str:
    return "alive, upright:<joint>[:<tol>], or package.module:fn"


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
        except (Exception, SystemExit) as exc:  # sys.exit() in the user's code is its failure too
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


def held_steps(steps: int) -> int:
    """How many of the last states a held success satisfies its predicate on: HELD_SHARE of ``steps + 1`` states,
    at least 2."""
    return max(2, int(round(HELD_SHARE * (int(steps) + 1))))


def state_predicate(predicate: Predicate | None, env: Any) -> Callable[[np.ndarray], bool] | None:
    """The success predicate as a function of one state: the env's own ``is_success`` (``predicate`` None), a rule
    or function of the final state; None for a predicate of the whole trajectory (``alive`` among them)."""
    if predicate is None:
        return lambda state: bool(env.is_success(state))
    if predicate.wants_trajectory:
        return None
    return lambda state: predicate({"final_state": state})


def held_fraction(states: list[np.ndarray], labels: list[int], predicate: Callable[[np.ndarray], bool],
                  steps: int) -> float | None:
    """The share of the successes (label 1) that are held (``states``: one (T, n) array per trajectory); None
    without a success. A success is held when its predicate holds on each of its last ``held_steps(steps)`` states,
    or when its last run of states meeting the predicate is its first (it arrived late and has not left). It is not
    held when it met the predicate before, left, and is back for fewer than that at the end: a pass."""
    k = held_steps(steps)
    held = []
    for st, y in zip(states, labels):
        if not y:
            continue
        meets = [bool(predicate(s)) for s in st]
        start = len(meets) - next((i for i, m in enumerate(reversed(meets)) if not m), len(meets))
        held.append(len(meets) - start >= k or not any(meets[:start]))
    return round(float(np.mean(held)), 4) if held else None


def held_warning(fraction: float | None, steps: int) -> str | None:
    """The one line collect says when ``fraction`` is under HELD_WARN (None otherwise)."""
    if fraction is None or fraction >= HELD_WARN:
        return None
    return (f"only {fraction:.0%} of the successes stay: the others met the success predicate before, left, and meet it "
            f"again on fewer than their last {held_steps(steps)} states. The label may be the phase of a motion passing "
            "the goal, not a state the system stays in; the Morse graph then has no success attractor "
            "(docs/environments.md, held successes)")


def phase_hint(graph: dict[str, Any]) -> str:
    """The clause score and the report add to "the graph alone does not separate the outcomes" when the data's
    successes are mostly not held (``graph["success_held"]``, collect's figure, under HELD_WARN); else ""."""
    held = graph.get("success_held")
    if held is None or held >= HELD_WARN:
        return ""
    return (f"; only {held:.0%} of the data's successes stay in the goal (success_held): the label may be the phase "
            "of a motion passing it, which no attractor holds (docs/environments.md, held successes)")
