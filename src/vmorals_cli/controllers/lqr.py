"""Torque-limited LQR on the linearised control-step map of an environment.

The linearisation is numerical: central differences of one control step (``control_dt`` of MuJoCo physics, the
action held) around the upright equilibrium, so the gains fit exactly the discrete system collect simulates. The
gains solve the discrete algebraic Riccati equation; the action is clipped to the action space (the torque limit),
which is what makes the outcome depend on the initial state.
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

import numpy as np
import scipy.linalg

__all__ = ["LQRController", "PendulumLQR", "CartPoleLQR", "AcrobotLQR", "linearise", "dlqr"]


def _step_map(env: Any, data: Any, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    import mujoco

    nq = env.model.nq
    mujoco.mj_resetData(env.model, data)
    data.qpos[:] = x[:nq]
    data.qvel[:] = x[nq:]
    data.ctrl[:] = u
    mujoco.mj_step(env.model, data, nstep=env.n_substeps)
    return np.concatenate([data.qpos, data.qvel]).astype(np.float64)


def linearise(env: Any, x0: np.ndarray, u0: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x_{k+1} = f(x_k, u_k) around (x0, u0), by central differences of the env's own physics."""
    import mujoco

    data = mujoco.MjData(env.model)
    n, m = x0.shape[0], u0.shape[0]
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        A[:, i] = (_step_map(env, data, x0 + d, u0) - _step_map(env, data, x0 - d, u0)) / (2 * eps)
    for j in range(m):
        d = np.zeros(m)
        d[j] = eps
        B[:, j] = (_step_map(env, data, x0, u0 + d) - _step_map(env, data, x0, u0 - d)) / (2 * eps)
    return A, B


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gain K (u = -K x) and the Riccati solution P of the discrete LQR problem."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


class LQRController:
    """u = clip(-K (x - x*)), x* the upright equilibrium (all zeros), angles wrapped to [-pi, pi).

    ``cutoff = (i, a)``: once |state[i]| (wrapped) exceeds ``a``, the controller gives up for the rest of the
    trajectory (action 0), as a safety cut-off does on a real rig. Without it a saturated LQR keeps trying to catch a
    fallen pole on every turn, and which turn succeeds is sensitive to the smallest change of the start.
    """

    #: Diagonal of the state cost Q (in the env's state order).
    q_diag: ClassVar[tuple[float, ...]] = ()
    #: Diagonal of the action cost R (in ctrl units of the action space).
    r_diag: ClassVar[tuple[float, ...]] = (1.0,)
    uses_frames: ClassVar[bool] = False
    #: (state index, angle): give up (action 0) once the wrapped |state[index]| exceeds the angle; None = never.
    cutoff: ClassVar[tuple[int, float] | None] = None

    def __init__(
        self,
        env: Any,
        *,
        q_diag: Sequence[float] | None = None,
        r_diag: Sequence[float] | None = None,
        cutoff: Sequence[float] | float | bool | None = None,
    ):
        """Options (``vmorals collect --controller-option KEY=VALUE``; left out = the class's value): ``q_diag`` and
        ``r_diag``, the cost diagonals; ``cutoff``, ``[index, angle]``, an angle alone (on the class's cut-off index,
        else the first angle of the state) or ``false`` for none."""
        n = env.observation_space.shape[0]
        m = env.action_space.shape[0]
        self.low = np.asarray(env.action_space.low, dtype=np.float64)
        self.high = np.asarray(env.action_space.high, dtype=np.float64)
        self.angle_mask = np.asarray(env.angle_mask(), dtype=bool)
        self.q_diag = _diag("q_diag", self.q_diag if q_diag is None else q_diag, n)
        self.r_diag = _diag("r_diag", self.r_diag if r_diag is None else r_diag, m)
        if cutoff is not None:
            self.cutoff = _cutoff(cutoff, type(self).cutoff, self.angle_mask)
        self.x_star = np.zeros(n)
        A, B = linearise(env, self.x_star, np.zeros(m))
        self.K, self.P = dlqr(A, B, np.diag(self.q_diag), np.diag(self.r_diag))
        self.given_up = False

    def error(self, obs: np.ndarray) -> np.ndarray:
        e = np.asarray(obs, dtype=np.float64) - self.x_star
        e[self.angle_mask] = (e[self.angle_mask] + np.pi) % (2 * np.pi) - np.pi
        return e

    def reset(self, state: np.ndarray) -> None:
        self.given_up = False

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        e = self.error(obs)
        if self.cutoff is not None:
            i, angle = self.cutoff
            self.given_up = self.given_up or abs(e[i]) > angle
            if self.given_up:
                return np.zeros(self.low.shape, dtype=np.float32)
        return np.clip(-self.K @ e, self.low, self.high).astype(np.float32)


def _diag(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    try:
        diag = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of {n} numbers, got {values!r}") from None
    if len(diag) != n or any(not v >= 0 for v in diag):
        raise ValueError(f"{name} must be a list of {n} numbers >= 0, got {list(values)!r}")
    return diag


def _cutoff(value: Any, default: tuple[int, float] | None, angles: np.ndarray) -> tuple[int, float] | None:
    """The ``cutoff`` option as (state index, angle), or None for ``false``."""
    if value is False:
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        index = default[0] if default is not None else int(np.flatnonzero(angles)[0]) if angles.any() else 0
        return index, float(value)
    try:
        i, a = value
        index, angle = int(i), float(a)
    except (TypeError, ValueError):
        raise ValueError(f"cutoff must be [index, angle], an angle or false, got {value!r}") from None
    if not 0 <= index < angles.size:
        raise ValueError(f"cutoff index {index} is not a state index (0..{angles.size - 1})")
    return index, angle


class PendulumLQR(LQRController):
    """LQR balance of the pendulum; the 1 N·m limit makes large starts fall over."""

    q_diag = (10.0, 1.0)
    r_diag = (1.0,)


class CartPoleLQR(LQRController):
    """LQR balance of the pole that also brings the cart to the centre; the force limit makes large starts fail.

    It gives up once the pole is more than 0.8 rad from upright (the cut-off of LQRController): the outcome is then
    "caught" or "fallen", a genuine bistable split of the starts (without it, 2.5 % of the outcomes flip when the
    start moves by 1e-4; with it, 0.3 % flip at 1e-3; measured on 300 starts, docs/environments.md)."""

    q_diag = (1.0, 10.0, 0.1, 0.5)
    r_diag = (1.0,)
    cutoff = (1, 0.8)


class AcrobotLQR(LQRController):
    """LQR balance of the acrobot at the top with the elbow motor alone (the shoulder is unactuated).

    The torque limit makes the caught starts a thin strip of the (shoulder, elbow) plane, where the centre of mass
    is nearly over the shoulder: on `acrobot-balance`'s starts (at rest, ±0.1 rad) it catches about a quarter
    (docs/environments.md). The swing-up's catch (controllers.acrobot) is this LQR."""

    q_diag = (10.0, 10.0, 1.0, 1.0)
    r_diag = (1.0,)
