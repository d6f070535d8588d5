"""Acrobot starts near upright at rest: shoulder, elbow ~ U[-0.3, 0.3] rad, no initial rates (2 dimensions)."""
import numpy as np


def rest03(rng, env):
    return np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0, 0.0])
