"""End to end through the CLI: `vmorals run` (every stage, a preset at tiny sizes), resumability, status,
export-dot piped into Graphviz, and the MORALS state reference on the same trajectories."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

TINY = [
    "--set", "collect.n=10", "--set", "collect.steps=12", "--set", "collect.size=32", "--set", "collect.workers=1",
    "--set", "mask.size=16", "--set", "train.epochs=1", "--set", "train.history=2", "--set", "train.max_minutes=0",
    "--set", "graph.subdiv=3", "--set", "graph.steps=2",
]


def test_run_every_stage_then_resume_and_export(cli, tmp_path):
    res = cli("run", "--preset", "pendulum", "--latent-dim", "2", *TINY)
    assert res.exit_code == 0, res.output
    for section in ("collect", "mask", "train", "Morse graph", "Regions of attraction", "Score of model"):
        assert section in res.output
    for baseline in ("morse_graph", "majority", "logistic", "knn_5"):
        assert baseline in res.output
    proj = cli.project
    manifest = json.loads((proj / "manifest.json").read_text())["stages"]
    assert set(manifest) >= {"data", "mask", "train:vmorals", "graph:vmorals", "roa:vmorals", "score:vmorals"}
    assert manifest["train:vmorals"]["params"]["latent_dim"] == 2
    assert manifest["data"]["params"]["n"] == 10
    # the data's held successes reach the score (a low share explains a graph without both outcomes)
    held = manifest["data"]["figures"].get("success_held")
    score_json = json.loads((proj / "models/vmorals/score/score_val.json").read_text())
    assert "success_held" in manifest["data"]["figures"] and score_json["graph"]["success_held"] == held
    assert "report: models/vmorals/report.html" in res.output
    for rel in ("masks/preview.png", "models/vmorals/roa/roa.png", "models/vmorals/roa/morse_graph.png",
                "models/vmorals/report.html",
                "models/vmorals/recon_preview.png", "models/vmorals/score/score_val.json"):
        assert (proj / rel).is_file(), rel
    # the split is by trajectory and stored: no trajectory is in both parts
    split = json.loads((proj / "split.json").read_text())
    assert not set(split["train"]) & set(split["val"]) and len(split["train"]) + len(split["val"]) == 10

    # a second run does nothing again, and still shows the score
    again = cli("run", "--preset", "pendulum", "--latent-dim", "2", *TINY)
    assert again.exit_code == 0, again.output
    assert again.output.count("skipped") >= 5 and "Score of model" in again.output
    assert json.loads((proj / "manifest.json").read_text())["stages"]["train:vmorals"] == manifest["train:vmorals"]
    # a run-only field (threads, workers) does not redo a finished stage
    threads = cli("run", "--preset", "pendulum", "--latent-dim", "2", *TINY, "--set", "train.threads=1",
                  "--set", "collect.workers=2")
    assert threads.exit_code == 0 and threads.output.count("skipped") >= 5, threads.output

    # a changed graph setting redoes graph and everything after it (roa, score), not the training
    changed = cli("run", "--preset", "pendulum", "--latent-dim", "2", *TINY, "--set", "graph.steps=3")
    assert changed.exit_code == 0, changed.output
    after = json.loads((proj / "manifest.json").read_text())["stages"]
    assert after["train:vmorals"] == manifest["train:vmorals"] and after["graph:vmorals"]["params"]["steps"] == 3
    skipped = [line.split(":")[0] for line in changed.output.splitlines() if line.endswith("skipped")]
    assert skipped == ["collect", "mask", "train"], changed.output
    assert after["roa:vmorals"]["upstream"]["graph:vmorals"] == after["graph:vmorals"]["run_id"]

    status = cli("status")
    assert status.exit_code == 0 and "stale" not in status.output and "missing" not in status.output

    dot = cli("export-dot")
    assert dot.exit_code == 0, dot.output
    assert dot.stdout.lstrip().startswith("digraph")
    if shutil.which("dot"):
        svg = subprocess.run(["dot", "-Tsvg"], input=dot.stdout, capture_output=True, text=True, check=True)
        assert "<svg" in svg.stdout

    # MORALS on the true states of the very same trajectories, beside it in the same project
    morals = cli("run", "--preset", "pendulum", "--observations", "state", *TINY)
    assert morals.exit_code == 0, morals.output
    stages = json.loads((proj / "manifest.json").read_text())["stages"]
    assert stages["train:morals"]["params"]["observations"] == "state"
    assert stages["data"] == manifest["data"]  # not collected again
    assert cli("status").output.count("stale") == 0


def test_dry_run_prints_the_resolved_preset_and_writes_nothing(cli):
    res = cli("run", "--preset", "cartpole", "--latent-dim", "2", "--seed", "7", "--dry-run")
    assert res.exit_code == 0, res.output
    assert "cartpole" in res.output and "latent_dim" in res.output
    assert not cli.project.exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "pendulm"], "Did you mean 'pendulum'"),
        (["--set", "train.no_such_field=1"], "unknown key(s) no_such_field"),
        (["--set", "trainepochs"], "must look like stage.field=value"),
        (["--observations", "pixels"], "--observations must be image or state"),
    ],
)
def test_run_bad_input_is_one_line(cli, args, message):
    res = cli("run", *args, "--dry-run")
    assert res.exit_code != 0
    assert message in res.output
    assert "Traceback" not in res.output


def test_stage_before_its_input_names_the_stage(cli):
    res = cli("graph")
    assert res.exit_code != 0
    assert "vmorals train" in res.output and "Traceback" not in res.output


def test_every_preset_builds_valid_configs(cli):
    from vmorals_cli import pipeline, stages
    from vmorals_cli.project import Project

    for name in pipeline.available_presets():
        table = pipeline.load_preset(name)
        steps = pipeline.plan(Project(cli.project), table, [st.name for st in stages.STAGES], "vmorals")
        assert [s.stage for s in steps] == ["collect", "mask", "train", "graph", "roa", "score"]
        # cartpole-vision: cartpole, another controller; acrobot: the balance task, acrobot-swingup the swing-up
        env = {"acrobot": "acrobot-balance"}.get(name, name.partition("-")[0])
        assert steps[0].config.env == env


def test_a_config_field_added_later_does_not_redo_a_finished_stage(cli):
    """A record made before a config field existed counts that field as its default."""
    from vmorals_cli import pipeline
    from vmorals_cli.project import Project

    project = Project(cli.project)
    table = pipeline.load_preset("pendulum")
    (step,) = pipeline.plan(project, table, ["graph"], "vmorals")
    params = dict(step.params)
    project.start("train", "vmorals", params={}).finish(outputs=[])
    older = {k: v for k, v in params.items() if k != "lipschitz_quantile"}  # as an older version recorded it
    project.start("graph", "vmorals", params=older).finish(outputs=[], upstream=["train:vmorals"])
    (again,) = pipeline.plan(project, table, ["graph"], "vmorals")
    assert again.skip_reason == "done with these parameters"
    table["graph"]["subdiv"] = 3
    (changed,) = pipeline.plan(project, table, ["graph"], "vmorals")
    assert changed.skip_reason == ""


def test_a_record_made_before_an_option_that_changes_the_result_is_redone(cli):
    """A refit recorded before --refit-clip was not clipped (and one before --refit-keep kept its lowest-total epoch),
    a training before --dyn-noise had no denoising term and a graph before --valid-radius used the neighbours only: `vmorals run` redoes them rather than take them for runs
    of today's defaults (and one before --valid-quantile took the 0.95 quantile); a record without a refit, or that
    states the field, is kept."""
    from vmorals_cli import pipeline
    from vmorals_cli.project import Project

    project = Project(cli.project)
    table = pipeline.load_preset("pendulum")
    train_step, graph_step = pipeline.plan(project, table, ["train", "graph"], "vmorals")
    train, graph = dict(train_step.params), dict(graph_step.params)
    assert train["dyn_refit"] > 0 and train["refit_clip"] == 1.0 and graph["valid_radius"] == "auto"

    def skip(train_rec, graph_rec):
        project.start("train", "vmorals", params=train_rec).finish(outputs=[])
        project.start("graph", "vmorals", params=graph_rec).finish(outputs=[], upstream=["train:vmorals"])
        return [s.skip_reason for s in pipeline.plan(project, table, ["train", "graph"], "vmorals")]

    done = "done with these parameters"
    assert skip(train, graph) == [done, done]
    without = {k: v for k, v in train.items() if k != "refit_clip"}
    assert skip(without, graph) == ["", ""]  # an unclipped refit: train runs again (and so does the graph of it)
    assert skip({k: v for k, v in train.items() if k != "dyn_noise"}, graph) == ["", ""]
    # a refit made before --refit-keep kept its lowest-total epoch: redone by today's rule
    assert train["refit_keep"] == "starts"
    assert skip({k: v for k, v in train.items() if k != "refit_keep"}, graph) == ["", ""]
    assert skip({**train, "refit_keep": "loss"}, graph) == ["", ""]
    assert skip(train, {k: v for k, v in graph.items() if k != "valid_radius"}) == [done, ""]
    # a graph made before --valid-quantile took the 0.95 quantile: redone at today's 0.99
    assert graph["valid_quantile"] == 0.99
    assert skip(train, {k: v for k, v in graph.items() if k != "valid_quantile"}) == [done, ""]
    assert skip(train, {**graph, "valid_quantile": 0.95}) == [done, ""]
    table["train"]["dyn_refit"] = 0  # no refit: the clip never mattered, so its absence is today's default
    train_step, graph_step = pipeline.plan(project, table, ["train", "graph"], "vmorals")
    assert skip({k: v for k, v in train_step.params.items() if k != "refit_clip"}, dict(graph_step.params)) == [done, done]
    # the CartPole preset holds the final sets (--w-hold 1): its refits made before the hold term are redone
    table = pipeline.load_preset("cartpole")
    train_step, graph_step = pipeline.plan(project, table, ["train", "graph"], "vmorals")
    train, graph = dict(train_step.params), dict(graph_step.params)
    assert train["w_hold"] == 1.0
    assert skip(train, graph) == [done, done]
    assert skip({k: v for k, v in train.items() if k not in ("w_hold", "hold_steps")}, graph) == ["", ""]


def test_set_none_unsets_a_field_that_may_be_unset_and_is_refused_elsewhere(cli):
    """TOML has no null: `--set graph.delta=none` takes the preset's δ = 0 back to the Lipschitz rule."""
    from vmorals_cli.pipeline import apply_override

    preset = {"graph": {"delta": 0.0}}
    apply_override(preset, "graph.delta=none")
    assert preset["graph"]["delta"] is None
    apply_override(preset, "graph.delta=0.01")
    assert preset["graph"]["delta"] == 0.01
    res = cli("run", "--preset", "pendulum", "--set", "graph.delta=none", "--dry-run")
    assert res.exit_code == 0, res.output
    res = cli("run", "--preset", "pendulum", "--set", "train.epochs=none", "--dry-run")  # not a field that may be unset
    assert res.exit_code != 0 and "epochs" in res.output and "Traceback" not in res.output
