"""MORALS sees hinge angles as (cos, sin): which columns are angles comes from the dataset's environment."""

from __future__ import annotations

import numpy as np

from vmorals_cli.project import Project
from vmorals_cli.dataset import angle_columns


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


def test_recorded_angles_are_used_without_building_the_env(tmp_path):
    proj = Project(tmp_path / "p")
    # collect/import record one bool per state column; the env named here does not exist: it is not built
    proj.start("data", params={"env": "no_such_env"}).finish(outputs=[], extra={"angles": [False, True, False]})
    assert angle_columns(proj, 3).tolist() == [False, True, False]
    assert not angle_columns(proj, 4).any()  # another width: no column is an angle


def test_recorded_angles_agree_with_the_env_fallback(tmp_path):
    from vmorals_cli import registry

    for env_name in ("pendulum", "cartpole", "acrobot"):
        env = registry.load(registry.ENV_GROUP, env_name)(render_mode=None, size=16)
        n = len(env.state_names)
        env.close()
        old = angle_columns(_record_env(tmp_path / f"old_{env_name}", env_name), n)
        proj = Project(tmp_path / f"new_{env_name}")
        proj.start("data", params={"env": env_name}).finish(outputs=[], extra={"angles": old.tolist()})
        assert angle_columns(proj, n).tolist() == old.tolist()
