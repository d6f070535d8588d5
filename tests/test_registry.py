"""Entry-point registry and module:attr specs."""

from __future__ import annotations

import pytest

from vmorals_cli import registry
from vmorals_cli.errors import PluginError


def test_builtins_are_registered_as_entry_points():
    envs = registry.entries(registry.ENV_GROUP)
    assert {"pendulum", "cartpole", "acrobot"} <= set(envs)
    assert all(e.dist == "vmorals-cli" for e in envs.values())
    assert "lqr" in registry.controller_names("pendulum")
    assert "lqr" not in registry.controller_names("acrobot")


def test_unknown_name_suggests_the_closest():
    with pytest.raises(PluginError, match="Did you mean 'pendulum'"):
        registry.load(registry.ENV_GROUP, "pendulm")


def test_spec_errors_are_one_line():
    with pytest.raises(PluginError, match="failed to import"):
        registry.load_spec("no_such_module_xyz:thing", "controller")
    with pytest.raises(PluginError, match="has no attribute"):
        registry.load_spec("json:nope", "controller")
    with pytest.raises(PluginError, match="must look like"):
        registry.load_spec("json", "controller")
    assert registry.load_spec("json:dumps", "controller")([1]) == "[1]"
