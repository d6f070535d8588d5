"""vmorals: regions of attraction of controlled systems from camera images alone (V-MORALS).

The package import stays light: torch, mujoco and cv2 are imported by the modules that use them. The Python API
of a trained model: ``from vmorals_cli import Predictor; Predictor.load(project_dir).predict(frames)``
(docs/predict.md).
"""

from typing import Any

__version__ = "0.1.0"
__all__ = ["__version__", "Predictor", "Prediction", "Predictions"]


def __getattr__(name: str) -> Any:  # the API is imported on first use, so `import vmorals_cli` stays light
    if name in ("Predictor", "Prediction", "Predictions"):
        from . import predictor

        return getattr(predictor, name)
    raise AttributeError(f"module 'vmorals_cli' has no attribute {name!r}")
