"""Acrobot swing-up: energy shaping through collocated partial feedback linearisation (Spong 1995) with an LQR
catch near the top.

Away from the top, the elbow is driven to follow ``q2dd* = -kp*q2 - kd*q2_dot + ke*(E_top - E)*sat(q1_dot)``:
the PD part keeps the arm nearly straight, the last term pumps the total energy ``E`` (MuJoCo's kinetic +
potential) towards that of the upright rest state. The elbow torque realising ``q2dd*`` comes from the mass
matrix and bias forces of MuJoCo (partial feedback linearisation) and is clipped to the torque limit. When the
LQR cost-to-go ``x' P x`` of the state falls under ``catch``, the LQR gains (from the linearised control-step map,
as in lqr.py) take over.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .lqr import AcrobotLQR

__all__ = ["AcrobotSwingUp"]


class AcrobotSwingUp(AcrobotLQR):
    #: PD gains on the elbow and energy-pumping gain.
    kp: ClassVar[float] = 20.0
    kd: ClassVar[float] = 5.0
    ke: ClassVar[float] = 8.0
    #: LQR takes over when x' P x is below this.
    catch: ClassVar[float] = 1000.0

    def __init__(
        self,
        env: Any,
        *,
        kp: float | None = None,
        kd: float | None = None,
        ke: float | None = None,
        catch: float | None = None,
        **lqr_options: Any,
    ):
        """Options: the gains ``kp``, ``kd``, ``ke`` and ``catch`` (left out = the class's value) and those of
        :class:`~.lqr.LQRController` (``q_diag``, ``r_diag``, ``cutoff``)."""
        import mujoco

        super().__init__(env, **lqr_options)
        for name, value in (("kp", kp), ("kd", kd), ("ke", ke), ("catch", catch)):
            if value is not None:
                setattr(self, name, float(value))
        self._mj = mujoco
        self.model = env.model
        self.data = mujoco.MjData(env.model)
        self.gear = float(env.model.actuator_gear[0, 0])
        self.e_top = self._energy(np.zeros(4))

    def _forward(self, x: np.ndarray) -> None:
        self.data.qpos[:] = x[:2]
        self.data.qvel[:] = x[2:]
        self._mj.mj_forward(self.model, self.data)

    def _energy(self, x: np.ndarray) -> float:
        self._forward(x)
        return float(self.data.energy[0] + self.data.energy[1])

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        e = self.error(obs)
        if e @ self.P @ e < self.catch:
            return super().act(obs, frame)
        x = np.asarray(obs, dtype=np.float64)
        self._forward(x)
        M = np.zeros((2, 2))
        self._mj.mj_fullM(self.model, self.data, M)
        h = np.array(self.data.qfrc_bias) - np.array(self.data.qfrc_passive)
        energy = float(self.data.energy[0] + self.data.energy[1])
        q2, d1, d2 = e[1], x[2], x[3]
        v = -self.kp * q2 - self.kd * d2 + self.ke * (self.e_top - energy) * np.clip(d1, -1.0, 1.0)
        # shoulder unactuated: M11 q1dd + M12 q2dd + h1 = 0  ->  elbow torque for q2dd = v
        tau = (M[1, 1] - M[1, 0] * M[0, 1] / M[0, 0]) * v + h[1] - M[1, 0] * h[0] / M[0, 0]
        return np.clip(np.array([tau / self.gear]), self.low, self.high).astype(np.float32)
