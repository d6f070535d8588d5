"""Commands built from config dataclasses (vmorals_cli.config.option + cli.options.config_command)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest
import typer
from typer.testing import CliRunner

from vmorals_cli.config import option
from vmorals_cli.errors import UsageError


def _pair(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--box takes two comma-separated integers, got {text!r}") from None
    return a, b


@dataclass
class ToyConfig:
    name: str = option("toy", "The name.", "--name", "-n")
    level: float | None = option(None, "A level.", show_default="none")
    switch: bool = option(True, "A switch.", "--switch/--no-switch")
    box: tuple[int, int] | None = option(None, "A box a,b.", parse=_pair)
    hidden: int = option(3, "Not on the command line.", cli=False)


def _app(seen: list) -> typer.Typer:
    from vmorals_cli.cli.options import config_command, extra_option

    app = typer.Typer()

    @app.callback()
    def main() -> None:
        pass

    @app.command("toy")
    @config_command(ToyConfig, extra=(extra_option("loud", False, "--loud", help="Say more."),))
    def toy(ctx: typer.Context, cfg: ToyConfig, loud: bool) -> None:
        """A toy command."""
        seen.append((cfg, loud))

    return app


def test_defaults_and_help_come_from_the_dataclass():
    seen: list = []
    app = _app(seen)
    r = CliRunner().invoke(app, ["toy"])
    assert r.exit_code == 0, r.output
    assert seen == [(ToyConfig(), False)]
    help_text = CliRunner().invoke(app, ["toy", "--help"]).output
    for text in ("--name", "The name.", "--level", "--no-switch", "--box", "--loud", "A toy command."):
        assert text in help_text
    assert "--hidden" not in help_text


def test_values_are_parsed_into_the_config():
    seen: list = []
    r = CliRunner().invoke(_app(seen), ["toy", "-n", "x", "--level", "0.5", "--no-switch", "--box", "2,3", "--loud"])
    assert r.exit_code == 0, r.output
    assert seen == [(ToyConfig(name="x", level=0.5, switch=False, box=(2, 3)), True)]


def test_a_bad_parsed_value_is_one_line():
    r = CliRunner().invoke(_app([]), ["toy", "--box", "2"])
    assert r.exit_code == 2 and "--box takes two" in r.output and "Traceback" not in r.output


STAGE_CONFIGS = [("collect", "collect", "CollectConfig"), ("mask", "masking", "MaskConfig"),
                 ("import", "importer", "ImportConfig"), ("train", "train", "TrainConfig"),
                 ("graph", "graph", "GraphConfig"), ("roa", "roa", "RoaConfig"), ("score", "score", "ScoreConfig")]


def _config(module: str, cls: str) -> type:
    import importlib

    return getattr(importlib.import_module(f"vmorals_cli.{module}"), cls)


@pytest.mark.parametrize("command, module, cls", STAGE_CONFIGS)
def test_every_config_field_is_an_option_of_its_command(command, module, cls):
    from vmorals_cli.cli.app import app

    config = _config(module, cls)
    help_text = CliRunner().invoke(app, [command, "--help"], terminal_width=200).output
    for f in dataclasses.fields(config):
        if f.metadata.get("cli", True):
            if f.metadata.get("argument"):
                flag = f.name
            else:
                flag = (f.metadata.get("flags") or ("--" + f.name.replace("_", "-"),))[0].split("/")[0]
            assert flag in help_text, (command, flag)
            assert f.metadata["help"], f"{cls}.{f.name} has no help"


@pytest.mark.parametrize("command, module, cls", STAGE_CONFIGS)
def test_check_changes_nothing(command, module, cls):
    """A stage's config has one validation, ``check()``, which fills in no default (``resolved()`` returns a copy)."""
    config = _config(module, cls)
    cfg = config()
    before = dataclasses.asdict(cfg)
    cfg.check()
    assert dataclasses.asdict(cfg) == before
    if hasattr(cfg, "resolved"):
        cfg.resolved()
        assert dataclasses.asdict(cfg) == before


#: The experimental train fields: measured, adopted by no preset (docs/training.md), so off `train --help`.
SET_ONLY_TRAIN_FIELDS = ("contrast_intra", "intra_ramp", "recon_rollout", "refit_schedule")


def test_the_experimental_train_fields_are_set_only():
    """No `train` flag for them; the config keeps them (the record holds them, `vmorals run --set` sets them) and a
    bad value is named by its field."""
    from vmorals_cli.cli.app import app
    from vmorals_cli.config import flag_of
    from vmorals_cli.train import TrainConfig

    help_text = CliRunner().invoke(app, ["train", "--help"], terminal_width=200).output
    names = {f.name: f for f in dataclasses.fields(TrainConfig)}
    for name in SET_ONLY_TRAIN_FIELDS:
        assert "--" + name.replace("_", "-") not in help_text, name
        assert names[name].metadata["cli"] is False and names[name].metadata["help"]
        assert flag_of(TrainConfig(), name) == name
    assert "--hold-steps" in help_text  # the adopted refit options stay
    with pytest.raises(UsageError, match="^contrast_intra must be at least 0"):
        TrainConfig(contrast_intra=-1.0).check()


def test_check_is_one_line_usage_error():
    from vmorals_cli.collect import CollectConfig
    from vmorals_cli.importer import ImportConfig
    from vmorals_cli.masking import MaskConfig

    for cfg, text in [(CollectConfig(n=0), "-n must be positive"), (MaskConfig(crop=(5, 5, 1, 1)), "--crop"),
                      (ImportConfig(format="xx"), "--format 'xx'"), (ImportConfig(subsample=0), "--subsample")]:
        with pytest.raises(UsageError, match=text):
            cfg.check()


def test_collect_resolved_fills_the_env_defaults():
    from vmorals_cli.collect import CollectConfig

    cfg = CollectConfig()
    res = cfg.resolved()
    assert res.controller and res.steps and cfg.controller is None and cfg.steps is None
    assert res.resolved() == res


def test_repeatable_and_positional_options(monkeypatch, tmp_path):
    """--controller-option (repeatable, parsed into a dict), import's positional DIR (a path kept as a string)."""
    import vmorals_cli.collect as collect
    import vmorals_cli.importer as importer
    from vmorals_cli.cli.app import app

    seen: list = []

    def fake_run(project, cfg, callbacks=None):
        seen.append((cfg, getattr(callbacks, "progress", None)))
        raise KeyboardInterrupt

    monkeypatch.setattr(collect, "run", fake_run)
    monkeypatch.setattr(importer, "run", fake_run)
    p = ["-p", str(tmp_path / "p")]
    CliRunner().invoke(app, [*p, "collect", "--controller-option", "cutoff=0.5", "--controller-option", "x=[1, 2]",
                             "--no-progress"])
    CliRunner().invoke(app, [*p, "import", "./some/dir/", "--states"])
    assert seen[0] == (collect.CollectConfig(controller_options={"cutoff": 0.5, "x": [1, 2]}), False)
    assert seen[1][0] == importer.ImportConfig(source="some/dir", format="states")


def test_verbose_adds_the_underlying_error(tmp_path):
    from vmorals_cli.cli.app import app

    args = ["-p", str(tmp_path / "p"), "collect", "--env", "nosuchmodule_xyz:Thing", "-n", "2"]
    quiet = CliRunner().invoke(app, args)
    loud = CliRunner().invoke(app, ["-v", *args])
    assert quiet.exit_code == loud.exit_code != 0
    assert "cause: ModuleNotFoundError" in loud.output and "cause:" not in quiet.output
    assert "Traceback" not in loud.output
