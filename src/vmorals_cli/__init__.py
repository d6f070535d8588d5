"""vmorals: regions of attraction of controlled systems from camera images alone (V-MORALS).

The package import stays light: torch, mujoco and cv2 are imported by the modules that use them.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
