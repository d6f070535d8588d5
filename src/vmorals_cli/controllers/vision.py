"""``cartpole.vision-lqr``: the cart-pole's LQR acting on a state estimated from the rendered frame alone.

Each step the controller gets the frame collect renders of the current state (the state the action is applied
from, at collect's ``--size``) and never looks at the state ``obs`` it is passed, nor at the state ``reset`` is given.
From the frame it estimates
- the cart position ``x``: the centroid of the cart's pixels, mapped to metres by a calibration table;
- the pole angle ``theta``: the direction from the cart's centroid (the pivot) to the centroid of the pole's pixels,
  through a second calibration table (it removes the small bias of the part of the pole hidden behind the cart);
- the rates by finite differences of consecutive estimates over ``control_dt`` (0 at the first frame, which has no
  predecessor), optionally smoothed (option ``smoothing``).
Then it acts exactly as ``CartPoleLQR`` (a subclass: the same gains, clipping and 0.8 rad give-up cut-off, applied
to the estimate).

The pixels of the cart and of the pole are told apart by colour: every pixel's RGB is unmixed into a non-negative
amount of the cart's colour and of the pole's (the black background adds nothing, an anti-aliased edge pixel is a
fraction of a colour), and the amounts weight the centroids, so the estimates are sub-pixel. The colours and both
tables are a camera calibration made once, when the controller is built, by rendering known states through the env
itself (its size and camera): the colours from one frame and its segmentation render (which pixels show the cart,
which the pole), the tables from frames of the cart at 27 positions and of the pole at 31 angles. After that only
RGB frames are read.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..envs.base import body_names, segmentation_mask, wrap_angle
from .lqr import CartPoleLQR

__all__ = ["CartPoleVisionLQR", "FrameEstimator"]


class FrameEstimator:
    """(x, theta) of the cart-pole from one RGB frame of ``env`` (its size and camera), calibrated on that env."""

    #: The bodies whose colours are the cart's and the pole's.
    cart_body: ClassVar[str] = "cart"
    pole_body: ClassVar[str] = "pole_1"
    #: Calibration states: cart positions (m, pole upright) and pole angles (rad, cart at 0).
    calib_x: ClassVar[np.ndarray] = np.linspace(-1.3, 1.3, 27)
    calib_theta: ClassVar[np.ndarray] = np.linspace(-1.5, 1.5, 31)
    #: The least summed colour amount (in pixels) the cart and the pole must each cover in a frame.
    min_pixels: ClassVar[float] = 1.0

    def __init__(self, env: Any):
        self.size = int(env.size)
        kept = np.asarray(env.get_state(), dtype=np.float64)
        try:
            self.colours = self._colours(env)  # (3, 2): the cart's and the pole's RGB
            self.unmix = np.linalg.pinv(self.colours)
            n = len(kept)
            rows = [self._features(self._render(env, n, x, 0.0)) for x in self.calib_x]
            self.table_u = np.array([r[0] for r in rows])
            rows = [self._features(self._render(env, n, 0.0, t)) for t in self.calib_theta]
            self.table_phi = np.array([r[2] for r in rows])
        finally:
            env.set_state(kept)
        for name, table in (("cart position", self.table_u), ("pole angle", self.table_phi)):
            if not np.all(np.diff(table) > 0):
                raise ValueError(f"the {name} does not move monotonically in this camera's view: vision-lqr needs "
                                 "a side view of the cart-pole (the env's side camera)")

    @staticmethod
    def _render(env: Any, n: int, x: float, theta: float) -> np.ndarray:
        state = np.zeros(n)
        state[:2] = x, theta
        env.set_state(state)
        return env.render()

    def _colours(self, env: Any) -> np.ndarray:
        """The rendered colour of the cart and of the pole: the median of the brighter half of the pixels well
        inside each body's pixels (its segmentation mask eroded by one pixel), in one frame of a tilted pole."""
        if not callable(getattr(env, "render_segmentation", None)) or not hasattr(env, "model"):
            raise ValueError("vision-lqr calibrates its colours on the env's segmentation rendering: this env has none")
        frame = self._render(env, len(env.get_state()), 0.0, 0.5).astype(np.float64)
        seg = env.render_segmentation()
        names = body_names(env.model)
        body_of = np.asarray(env.model.geom_bodyid)
        colours = []
        for body in (self.cart_body, self.pole_body):
            if body not in names:
                raise ValueError(f"the env has no body {body!r}: vision-lqr is for the cart-pole")
            m = segmentation_mask(seg, body_of == names.index(body))
            inner = m & np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1)
            px = frame[inner if inner.any() else m]
            if len(px) == 0:
                raise ValueError(f"the body {body!r} covers no pixel of a {self.size} px frame of this camera: "
                                 "vision-lqr needs a side view, 32 px or more")
            px = px[np.argsort(px.sum(1))[len(px) // 2:]]
            colours.append(np.median(px, axis=0))
        return np.array(colours).T

    def _features(self, frame: np.ndarray) -> tuple[float, float, float]:
        """(cart centroid column, cart centroid row, image angle of the pole about the cart centroid), pixels."""
        frame = np.asarray(frame)
        if frame.shape != (self.size, self.size, 3):
            raise ValueError(f"vision-lqr was calibrated for frames of {self.size} px, got an array of shape "
                             f"{frame.shape}")
        amounts = np.clip(frame.reshape(-1, 3).astype(np.float64) @ self.unmix.T, 0.0, None)
        a, b = amounts[:, 0], amounts[:, 1]
        ca, cb = a.sum(), b.sum()
        if ca < self.min_pixels or cb < self.min_pixels:
            raise ValueError(f"no {'cart' if ca < self.min_pixels else 'pole'} in the frame (vision-lqr needs the "
                             "cart-pole's side view)")
        centre = np.arange(self.size) + 0.5  # pixel centres
        a2, b2 = a.reshape(self.size, self.size), b.reshape(self.size, self.size)
        uc, vc = a2.sum(0) @ centre / ca, a2.sum(1) @ centre / ca
        up, vp = b2.sum(0) @ centre / cb, b2.sum(1) @ centre / cb
        return float(uc), float(vc), float(np.arctan2(up - uc, vc - vp))

    def estimate(self, frame: np.ndarray) -> tuple[float, float]:
        """(x in m, theta in rad from upright) seen in ``frame``; outside the calibrated range, linear extrapolation
        (x) or the image angle itself (theta)."""
        u, _, phi = self._features(frame)
        x = _interp(u, self.table_u, self.calib_x)
        if self.table_phi[0] <= phi <= self.table_phi[-1]:
            theta = float(np.interp(phi, self.table_phi, self.calib_theta))
        else:
            theta = phi
        return x, float(wrap_angle(theta))


def _interp(v: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """np.interp continued linearly beyond the table's ends."""
    if v < xp[0]:
        return float(fp[0] + (v - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0]))
    if v > xp[-1]:
        return float(fp[-1] + (v - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2]))
    return float(np.interp(v, xp, fp))


class CartPoleVisionLQR(CartPoleLQR):
    """CartPoleLQR on the state estimated from the rendered frames only (module docstring); ``obs`` is ignored.

    Options: ``smoothing`` in [0, 1), the weight of the previous rate estimate in each new one (0: plain finite
    differences), and CartPoleLQR's ``q_diag``, ``r_diag``, ``cutoff``."""

    uses_frames = True
    #: v_k = smoothing * v_{k-1} + (1 - smoothing) * (p_k - p_{k-1}) / control_dt.
    smoothing: ClassVar[float] = 0.0

    def __init__(self, env: Any, *, smoothing: float | None = None, **kwargs: Any):
        super().__init__(env, **kwargs)
        if smoothing is not None:
            if isinstance(smoothing, bool) or not isinstance(smoothing, (int, float)) or not 0 <= smoothing < 1:
                raise ValueError(f"smoothing must be a number in [0, 1), got {smoothing!r}")
            self.smoothing = float(smoothing)
        self.dt = float(env.control_dt)
        self.estimator = FrameEstimator(env)
        self.reset(None)

    def reset(self, state: np.ndarray | None) -> None:
        """A new trajectory: forget the previous frame (``state`` is not looked at)."""
        super().reset(state)
        self.previous: np.ndarray | None = None
        self.rates = np.zeros(2)

    def estimate(self, frame: np.ndarray) -> np.ndarray:
        """The state (x, theta, x_dot, theta_dot) from this frame and the previous one (rates 0 at the first)."""
        pos = np.array(self.estimator.estimate(frame))
        if self.previous is not None:
            d = pos - self.previous
            d[1] = wrap_angle(d[1])
            self.rates = self.smoothing * self.rates + (1.0 - self.smoothing) * d / self.dt
        self.previous = pos
        return np.concatenate([pos, self.rates])

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        if frame is None:
            raise ValueError("vision-lqr acts from the rendered frame and got none (uses_frames = True)")
        return super().act(self.estimate(frame))
