"""MORALS sees hinge angles as (cos, sin): which columns are angles comes from the dataset's environment."""

from __future__ import annotations

import numpy as np

from vmorals_cli.project import Project
from vmorals_cli.train import angle_columns


def _record_env(tmp_path, env):
    proj = Project(tmp_path / "p")
    proj.start("data", params={"env": env} if env else {}).finish(outputs=[])
    return proj


def test_angle_columns_follow_the_env_joints(tmp_path):
    assert angle_columns(_record_env(tmp_path / "a", "pendulum"), 2).tolist() == [True, False]
    # cart-pole: the cart slides (not an angle), the pole hinges; velocities are never angles
    assert angle_columns(_record_env(tmp_path / "b", "cartpole"), 4).tolist() == [False, True, False, False]
    assert angle_columns(_record_env(tmp_path / "c", "acrobot"), 4).tolist() == [True, True, False, False]


def test_unknown_env_or_width_treats_no_column_as_angle(tmp_path):
    assert not angle_columns(_record_env(tmp_path / "a", None), 3).any()
    assert not angle_columns(_record_env(tmp_path / "b", "no_such_env"), 2).any()
    assert not angle_columns(_record_env(tmp_path / "c", "pendulum"), 1).any()
    assert isinstance(angle_columns(_record_env(tmp_path / "d", "pendulum"), 2), np.ndarray)
