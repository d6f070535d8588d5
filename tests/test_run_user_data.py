"""`vmorals run --preset X` on data the user brought: an imported dataset, or one collected with other settings.
The data are kept (one line says so), every later stage of the preset runs on them; `--set collect.force=true`
asks for the preset's own collect; a collect of the preset's own dataset settings still resumes / extends."""

from __future__ import annotations

import json

from test_import import make_png_dataset

from vmorals_cli.project import Project

#: the later stages at tiny sizes (no collect settings: the data are the user's)
LATER = ["--latent-dim", "2", "--set", "mask.size=16", "--set", "train.epochs=1", "--set", "train.history=2",
         "--set", "train.max_minutes=0", "--set", "graph.subdiv=3", "--set", "graph.steps=2"]


def stage_lines(output: str) -> dict[str, str]:
    return {ln.split(":", 1)[0]: ln.split(":", 1)[1].strip() for ln in output.splitlines()
            if ln.split(":", 1)[0] in ("collect", "mask", "train", "graph", "roa", "score")}


def test_preset_on_an_imported_dataset_runs_every_later_stage(cli, tmp_path):
    make_png_dataset(tmp_path / "pngs", n=8, frames=10)
    assert cli("import", str(tmp_path / "pngs")).exit_code == 0
    data = Project(cli.project).record("data")

    dry = cli("run", "--preset", "pendulum", *LATER, "--dry-run")
    assert dry.exit_code == 0, dry.output
    assert "source" in dry.output and "kept (below)" in dry.output  # the import's settings are shown
    assert stage_lines(dry.output)["collect"].startswith("the project's data were made by `vmorals import`")

    res = cli("run", "--preset", "pendulum", *LATER)
    assert res.exit_code == 0, res.output
    lines = stage_lines(res.output)
    assert lines["collect"].startswith("the project's data were made by `vmorals import` of "), res.output
    assert lines["collect"].endswith("not by this preset: kept; the preset's later stages run on them "
                                     "(--set collect.force=true replaces them with the preset's)")
    stages = json.loads((cli.project / "manifest.json").read_text())["stages"]
    assert stages["data"] == data  # not collected, not refused
    assert set(stages) >= {"mask", "train:vmorals", "graph:vmorals", "roa:vmorals", "score:vmorals"}
    assert stages["mask"]["params"]["size"] == 16 and stages["train:vmorals"]["params"]["latent_dim"] == 2
    assert "Score of model 'vmorals'" in res.output and "report: models/vmorals/report.html" in res.output

    again = cli("run", "--preset", "pendulum", *LATER)
    assert again.exit_code == 0, again.output
    assert [s for s, v in stage_lines(again.output).items() if v.endswith("skipped")] == \
        ["mask", "train", "graph", "roa", "score"]
    assert "kept" in stage_lines(again.output)["collect"]

    # asking for the preset's data: its collect runs and replaces the import (here only planned)
    force = cli("run", "--preset", "pendulum", *LATER, "--set", "collect.force=true", "--dry-run")
    assert force.exit_code == 0 and "controller" in force.output and "made by" not in force.output, force.output


def test_preset_on_a_collect_with_other_settings_keeps_it_and_a_matching_one_extends(cli):
    own = ["--env", "pendulum", "-n", "8", "--steps", "12", "--size", "32", "--seed", "5"]
    assert cli("collect", *own).exit_code == 0
    data = Project(cli.project).record("data")

    res = cli("run", "--preset", "pendulum", *LATER)
    assert res.exit_code == 0, res.output
    line = stage_lines(res.output)["collect"]
    assert line.startswith("the project's data were made by `vmorals collect` (env=pendulum, controller=lqr, "), line
    assert "steps=12, size=32, seed=5" in line and "n=8" in line and "kept" in line
    stages = json.loads((cli.project / "manifest.json").read_text())["stages"]
    assert stages["data"] == data and stages["score:vmorals"]["upstream"]
    assert stages["train:vmorals"]["upstream"]["mask"] == stages["mask"]["run_id"]

    # the preset with the dataset's own settings and more trajectories: its collect extends the data (resumes)
    same = ["--set", "collect.steps=12", "--set", "collect.size=32", "--set", "collect.seed=5"]
    plan = cli("run", "--preset", "pendulum", *LATER, *same, "--set", "collect.n=9", "--dry-run")
    assert plan.exit_code == 0 and "made by" not in plan.output, plan.output
    assert "to run" in plan.output.split("mask")[0]


def test_preset_from_a_toml_file_of_ones_own(cli, tmp_path, monkeypatch):
    """`run --preset FILE.toml`: a preset of the user's (the built-in presets' form), read from the current folder;
    a missing file or bad TOML is one line."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.toml").write_text('description = "mine"\n[collect]\nenv = "pendulum"\nn = 7\nsteps = 9\n'
                                        '[train]\nlatent_dim = 2\nepochs = 3\n[graph_d2]\nsubdiv = 5\n')
    res = cli("run", "--preset", "mine.toml", "--dry-run")
    assert res.exit_code == 0, res.output
    assert "preset mine.toml" in res.output
    rows, stage = {}, ""
    for line in res.output.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if len(cells) >= 3 and cells[1]:
            stage = cells[0] or stage
            rows[(stage, cells[1])] = cells[2]
    assert rows[("collect", "n")] == "7" and rows[("collect", "steps")] == "9" and rows[("train", "epochs")] == "3"
    assert rows[("graph", "subdiv")] == "5"  # its [graph_d2] table applies at d = 2, as a built-in preset's does
    for args, text in ((["--preset", "nothere.toml"], "preset file nothere.toml not found"),
                       (["--preset", "bad.toml"], "is not valid TOML")):
        (tmp_path / "bad.toml").write_text("[collect\nn = 3\n")
        res = cli("run", *args, "--dry-run")
        assert res.exit_code != 0 and "Traceback" not in res.output
        assert len(res.output.strip().splitlines()) == 1 and text in res.output, res.output
