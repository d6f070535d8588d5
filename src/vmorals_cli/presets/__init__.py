"""Presets of `vmorals run`: one TOML file per system (data, not code)."""
