"""``humanoid.balance``: a standing-balance controller for the dm_control humanoid (envs/humanoid.py).

Terms summed as joint torques and sent as ``torque / gear`` clipped to the actuators' [-1, 1]:

- **Implicit ("stable") PD toward the zero posture** (every joint at 0): over one control step ``dt`` the torque
  ``tau = -Kp (q + dt q') - Kd (q' + dt q'')`` uses the acceleration ``q''`` it produces, solved with the full
  mass matrix and the current bias, passive and contact forces,
  ``(M + dt Kd) q'' = -(bias - passive - constraint) - Kp (q + dt q') - Kd q'`` (Kp, Kd are zero on the root's
  six unactuated dofs). Plain joint PD at 40 Hz cannot hold the body up; this holds it with gains that would
  be unstable explicitly. Gains are per actuator, as multiples of its gear (``KP``, ``KD``, by joint group).
- **Ankle strategy**: the ankles push the centre of mass back over the feet, ``com_kp (c - f) + com_kd c'`` N·m
  on both ``ankle_y`` joints (fore-aft, x) and, with ``lateral`` (the default), with the sign of that joint's axis
  on both ``ankle_x`` joints (sideways, y); ``c`` is the whole body's centre of mass, ``f`` the centre of the two
  feet, ``c'`` the centre of mass velocity. The ankle motors saturate at 20 N·m each: a body tipped more than
  4-7 degrees (by heading) falls.
- **Hip strategy** (off by default): the same kind of term, ``hip_kp (c - f) + hip_kd c'``, on both ``hip_y`` (and,
  with ``lateral``, ``hip_x``) joints. Measured: it did not widen the recoverable tilt in any direction
  (docs/environments.md), so its gains are 0.

The action is a function of the observation alone (the env's state, qpos then qvel): the controller sets it on a
``MjData`` of its own and runs ``mj_forward`` there, so it never reads or changes the env's physics.
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np

__all__ = ["HumanoidBalance", "KP", "KD"]

#: Proportional gain per joint group, as a multiple of the actuator's gear (N·m per rad per unit of gear). A
#: joint's group is the first key its name contains.
KP: dict[str, float] = {"abdomen": 10.0, "hip_y": 5.0, "hip": 10.0, "knee": 3.0, "ankle": 5.0, "shoulder": 2.0,
                        "elbow": 1.0}
#: Derivative gain per joint group, as a multiple of the actuator's gear (N·m·s per rad per unit of gear).
KD: dict[str, float] = {"abdomen": 0.05, "hip_y": 0.05, "hip": 0.05, "knee": 0.02, "ankle": 0.05,
                        "shoulder": 0.05, "elbow": 0.02}


def _group_gain(name: str, table: dict[str, float]) -> float:
    for key, value in table.items():
        if key in name:
            return value
    raise ValueError(f"no gain for actuator {name!r} (groups: {', '.join(table)})")


class HumanoidBalance:
    """Implicit PD posture hold plus the ankle centre-of-mass term (module docstring)."""

    uses_frames: ClassVar[bool] = False
    #: N·m per metre of the centre of mass from the centre of the feet, on each ankle.
    com_kp: ClassVar[float] = 800.0
    #: N·m per m/s of the centre of mass velocity, on each ankle.
    com_kd: ClassVar[float] = 200.0
    #: Also the sideways term on the ankle_x joints.
    lateral: ClassVar[bool] = True
    #: N·m per metre of the centre of mass from the centre of the feet, on each hip (0: no hip strategy).
    hip_kp: ClassVar[float] = 0.0
    #: N·m per m/s of the centre of mass velocity, on each hip.
    hip_kd: ClassVar[float] = 0.0
    #: Multiplies every PD gain.
    gain_scale: ClassVar[float] = 1.0

    def __init__(self, env: Any, *, com_kp: float | None = None, com_kd: float | None = None,
                 lateral: bool | None = None, gain_scale: float | None = None,
                 hip_kp: float | None = None, hip_kd: float | None = None):
        """Options (``--controller-option KEY=VALUE``; left out = the class's value): ``com_kp``, ``com_kd`` (the
        ankle term's gains, N·m per m and per m/s), ``lateral`` (the sideways terms on the ankle_x / hip_x joints
        too), ``gain_scale`` (multiplies every PD gain, >= 0), ``hip_kp``, ``hip_kd`` (the hip term's gains)."""
        m = env.model
        self.model = m
        self.data = mujoco.MjData(m)
        for name in ("com_kp", "com_kd", "gain_scale", "hip_kp", "hip_kd"):
            value = locals()[name]
            if value is not None:
                if (isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value)
                        or name == "gain_scale" and value < 0):
                    raise ValueError(f"{name} must be a {'number >= 0' if name == 'gain_scale' else 'finite number'}, "
                                     f"got {value!r}")
                setattr(self, name, float(value))
        if lateral is not None:
            if not isinstance(lateral, bool):
                raise ValueError(f"lateral must be true or false, got {lateral!r}")
            self.lateral = lateral
        self.dt = float(getattr(env, "control_dt", 0.025))
        self.nq, self.nv = m.nq, m.nv
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or "" for a in range(m.nu)]
        joints = m.actuator_trnid[:, 0]
        self.gear = np.asarray(m.actuator_gear[:, 0], dtype=np.float64)
        self.qadr = np.asarray(m.jnt_qposadr[joints], dtype=np.int64)
        self.dadr = np.asarray(m.jnt_dofadr[joints], dtype=np.int64)
        kp = np.array([_group_gain(n, KP) for n in names]) * self.gear * self.gain_scale
        kd = np.array([_group_gain(n, KD) for n in names]) * self.gear * self.gain_scale
        self.kp_dof = np.zeros(m.nv)
        self.kd_dof = np.zeros(m.nv)
        self.kp_dof[self.dadr] = kp
        self.kd_dof[self.dadr] = kd
        self.low = np.asarray(env.action_space.low, dtype=np.float64)
        self.high = np.asarray(env.action_space.high, dtype=np.float64)
        # the ankle term: on ankle_y (x of the centre of mass) and ankle_x (y), signed by the joint axis
        self.ankle_y = np.array([i for i, n in enumerate(names) if "ankle_y" in n], dtype=np.int64)
        self.ankle_x = np.array([i for i, n in enumerate(names) if "ankle_x" in n], dtype=np.int64)
        self.sign_x = -np.sign(m.jnt_axis[joints[self.ankle_x], 0])
        self.hip_y = np.array([i for i, n in enumerate(names) if "hip_y" in n], dtype=np.int64)
        self.hip_x = np.array([i for i, n in enumerate(names) if "hip_x" in n], dtype=np.int64)
        self.sign_hx = -np.sign(m.jnt_axis[joints[self.hip_x], 0])
        self.feet = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in ("left_foot", "right_foot")])
        self.root_body = 1
        self._M = np.zeros((m.nv, m.nv))
        self._jac = np.zeros((3, m.nv))

    def reset(self, state: np.ndarray) -> None:
        pass

    def torques(self, state: np.ndarray) -> np.ndarray:
        """Joint torques (per actuator, N·m) for the state (qpos then qvel)."""
        m, d = self.model, self.data
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        d.qpos[:] = state[:self.nq]
        d.qvel[:] = state[self.nq:self.nq + self.nv]
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, self._M)
        qvel = d.qvel
        err = np.zeros(self.nv)
        err[self.dadr] = d.qpos[self.qadr]
        dt = self.dt
        rhs = -(d.qfrc_bias - d.qfrc_passive - d.qfrc_constraint) - self.kp_dof * (err + dt * qvel) - self.kd_dof * qvel
        qacc = np.linalg.solve(self._M + dt * np.diag(self.kd_dof), rhs)
        tau_dof = -self.kp_dof * (err + dt * qvel) - self.kd_dof * (qvel + dt * qacc)
        tau = tau_dof[self.dadr]
        mujoco.mj_jacSubtreeCom(m, d, self._jac, self.root_body)
        com = d.subtree_com[self.root_body]
        vcom = self._jac @ qvel
        feet = d.xpos[self.feet].mean(axis=0)
        tau[self.ankle_y] += self.com_kp * (com[0] - feet[0]) + self.com_kd * vcom[0]
        if self.lateral:
            tau[self.ankle_x] += self.sign_x * (self.com_kp * (com[1] - feet[1]) + self.com_kd * vcom[1])
        if self.hip_kp or self.hip_kd:
            tau[self.hip_y] += self.hip_kp * (com[0] - feet[0]) + self.hip_kd * vcom[0]
            if self.lateral:
                tau[self.hip_x] += self.sign_hx * (self.hip_kp * (com[1] - feet[1]) + self.hip_kd * vcom[1])
        return tau

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        return np.clip(self.torques(obs) / self.gear, self.low, self.high).astype(np.float32)
