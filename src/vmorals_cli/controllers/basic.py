"""``zero`` and ``random``: controllers for any env (registered unqualified), so collect runs on an env by id
(gym:/dmc:) without a trained policy.

- ``zero``: the action 0 every step, clipped into the action space (the nearest bound where 0 is outside it).
- ``random``: uniform in the action space's bounds, independently per step. Its generator is re-seeded at every
  trajectory start from (``seed``, the bytes of the first observation), so a dataset does not depend on the number
  of workers or their order (the initial observation is itself seeded per trajectory). Option ``seed`` (default 0).
"""

from __future__ import annotations

import hashlib
from typing import Any, ClassVar

import numpy as np

__all__ = ["ZeroController", "RandomController"]


class _Bounded:
    uses_frames: ClassVar[bool] = False

    def __init__(self, env: Any):
        space = env.action_space
        self.low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        self.dtype = getattr(space, "dtype", np.float32)

    def reset(self, state: np.ndarray) -> None:
        pass


class ZeroController(_Bounded):
    """a = clip(0, low, high)."""

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        return np.clip(np.zeros_like(self.low), self.low, self.high).astype(self.dtype)


class RandomController(_Bounded):
    """a ~ U[low, high] per step; re-seeded per trajectory from (seed, first observation)."""

    def __init__(self, env: Any, *, seed: int = 0):
        super().__init__(env)
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ValueError("random needs a bounded action space (finite low and high)")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, state: np.ndarray) -> None:
        digest = hashlib.sha256(np.ascontiguousarray(state, dtype=np.float64).tobytes()).digest()
        self.rng = np.random.default_rng([self.seed, int.from_bytes(digest[:8], "little")])

    def act(self, obs: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(self.dtype)
