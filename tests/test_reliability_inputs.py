"""Bad input never costs a traceback or a file (issue 13, "bad inputs" half of the reliability suite).

A table of bad inputs across collect, import, mask, train, graph, roa, score, export-dot, run and status, each run
against a copy of one small real project (built once for the module by tests/tiny_project.py). For every case:
the exit code is not 0, exactly one ``error:`` line names the problem (the expected text), there is no
traceback and no OpenCV/FFmpeg log line, and every file of the project is byte-for-byte what it was before the
command (hashed before and after; a case that edits a file first hashes after its edit). docs/reliability.md
("Bad input") describes the guarantee.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

import tiny_project

# --------------------------------------------------------------------------------------------- the project
@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """The tiny project up to score, plus a 4-dimensional model "d4" (for the grid-size cases)."""
    from vmorals_cli import train
    from vmorals_cli.project import Project

    root = tiny_project.build(tmp_path_factory.mktemp("inputs") / "proj")
    train.run(Project(root), train.TrainConfig(**{**tiny_project.TRAIN, "model": "d4", "latent_dim": 4}))
    return root


# --------------------------------------------------------------------------------------- edits of a copy
def _json(rel: str, edit, rehash: bool = False):
    """Edit the JSON file ``rel`` of the project (``edit(obj)`` returns the new object); ``rehash``: record the
    new content in the manifest (a folder handed over whole), so what follows the hash check is tested."""
    def setup(root: Path, tmp: Path) -> None:
        path = root / rel
        path.write_text(json.dumps(edit(json.loads(path.read_text()))))
        if rehash:
            tiny_project.rehash(root)
    return setup


def _manifest_stage(key: str, value):
    def edit(m):
        m["stages"][key] = value(m["stages"][key]) if callable(value) else value
        return m
    return _json("manifest.json", edit)


def _dir_instead(rel: str):
    """Replace the file ``rel`` by an (empty) directory of the same name."""
    def setup(root: Path, tmp: Path) -> None:
        path = root / rel
        path.unlink()
        path.mkdir()
    return setup


SCORE = "models/vmorals/score/score_val.json"


def _mkdir(rel: str):
    def setup(root: Path, tmp: Path) -> None:
        (root / rel).mkdir()
    return setup


def _write(rel: str, data: bytes, rehash: bool = False):
    def setup(root: Path, tmp: Path) -> None:
        path = root / rel
        if path.is_dir():
            shutil.rmtree(path)
        path.write_bytes(data)
        if rehash:
            tiny_project.rehash(root)
    return setup


def _truncate(rel: str):
    def setup(root: Path, tmp: Path) -> None:
        path = root / rel
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return setup


def _evil_checkpoint(root: Path, tmp: Path) -> None:
    """A checkpoint whose unpickling would create tmp/MARKER (the test checks it does not), recorded as its own."""
    class Payload:
        def __reduce__(self):
            return (exec, (f"open({str(tmp / 'MARKER')!r}, 'w').close()",))

    path = root / "models" / "vmorals" / "checkpoint.pt"
    ck = torch.load(path, weights_only=True)
    ck["extra"] = Payload()
    torch.save(ck, path)
    tiny_project.rehash(root)


def _source(kind: str, new_project: bool = False):
    """A source folder for `vmorals import` outside the project: tmp/src (``new_project``: import into the new
    project tmp/new instead of the copy)."""
    def setup(root: Path, tmp: Path) -> Path | None:
        src = tmp / "src"
        src.mkdir()
        if kind == "videos":
            (src / "a.mp4").write_bytes(b"garbage, not a video")
            (src / "b.mp4").write_bytes(b"\x00" * 64)
            (src / "labels.csv").write_text("a,1\nb,0\n")
        elif kind == "bad_label":
            for name in ("a", "b"):
                (src / f"{name}.csv").write_text("0.1,0.2\n0.3,0.4\n")
            (src / "labels.csv").write_text("a,1\nb,2\n")
        elif kind == "dup_stems":  # a.txt and a.csv: one name
            for name in ("a.txt", "a.csv", "b.csv"):
                (src / name).write_text("0.1,0.2\n0.3,0.4\n")
            (src / "labels.csv").write_text("a,1\nb,0\n")
        elif kind in ("label_twice", "label_path"):
            for name in ("a", "b"):
                (src / f"{name}.csv").write_text("0.1,0.2\n0.3,0.4\n")
            twice = "a,1\na.csv,0\nb,0\n" if kind == "label_twice" else "../a,1\nb,0\n"
            (src / "labels.csv").write_text(twice)
        elif kind in ("huge_png", "big_png"):  # a PNG header declaring 50 000 (16 000) px a side, then nothing
            import struct
            import zlib

            side = 50_000 if kind == "huge_png" else 16_000
            ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
            png = (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                   + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + b"\x00" * 64)
            for name in ("a", "b"):
                (src / name).mkdir()
                for t in range(3):
                    (src / name / f"frame_{t}.png").write_bytes(png)
            (src / "labels.csv").write_text("a,1\nb,0\n")
        return tmp / "new" if new_project else None
    return setup


def _lock_link(root: Path, tmp: Path) -> None:
    """.vmorals.lock a symbolic link to a file outside the project (whose content the hash covers)."""
    (tmp / "outside.txt").write_text("not vmorals' file\n")
    (root / ".vmorals.lock").symlink_to(tmp / "outside.txt")


def _preset(text: str):
    """A preset file tmp/p.toml holding ``text``."""
    def setup(root: Path, tmp: Path) -> None:
        (tmp / "p.toml").write_text(text.replace("{tmp}", str(tmp)))
    return setup


TINY_COLLECT = ["-n", "8", "--steps", "10", "--size", "16"]
TINY_TRAIN = ["--history", "2", "--latent-dim", "2", "--width", "4", "--hidden", "16", "--batch-size", "16",
              "--epochs", "1", "--threads", "1"]

# (id, command line, expected text of the error line, setup(root, tmp) or None, expected exit code or None)
CASES = [
    # collect
    ("collect-size-3", ["collect", "--size", "3"], "--size must be at least 8", None, 2),
    ("collect-size-huge", ["collect", "--size", "100000"], "--size must be at most 1024", None, 2),
    ("collect-n-0", ["collect", "-n", "0"], "-n must be positive", None, 2),
    ("collect-seed-negative", ["collect", "--seed", "-1"], "--seed must be at least 0", None, 2),
    ("collect-steps-0", ["collect", "--steps", "0"], "--steps must be positive", None, 2),
    ("collect-workers-0", ["collect", "--workers", "0"], "--workers must be positive", None, 2),
    ("collect-unknown-env", ["collect", "--env", "pendulm"], "unknown environment 'pendulm'", None, 1),
    ("collect-unknown-controller", ["collect", "--controller", "lqq"],
     "unknown controller 'lqq' for env 'pendulum'", None, 1),
    ("collect-unknown-option", ["collect", "--controller-option", "bogus=1"], "has no option 'bogus'", None, 1),
    ("collect-malformed-option", ["collect", "--controller-option", "cutoff"], "must look like KEY=VALUE", None, 2),
    ("collect-other-dataset", ["collect", *TINY_COLLECT, "--seed", "5"], "--force to replace them", None, 2),
    ("collect-data-is-a-file", ["collect", *TINY_COLLECT], "is a file, not a folder",
     _write("data", b"x"), 1),
    # import
    ("import-no-folder", ["import", "/nonexistent/vmorals/source"], "does not exist or is not a folder", None, 1),
    ("import-bad-format", ["import", "--format", "bogus", "."], "--format 'bogus' is not one of", None, 2),
    ("import-subsample-0", ["import", "--subsample", "0", "."], "--subsample must be >= 1", None, 2),
    ("import-size-4", ["import", "--size", "4", "."], "--size must be >= 8", None, 2),
    ("import-unreadable-videos", ["import", "{tmp}/src"], "cannot be opened", _source("videos", new_project=True),
     1),
    ("import-force-unreadable-videos", ["import", "{tmp}/src", "--force"], "cannot be opened", _source("videos"), 1),
    ("import-other-dataset", ["import", "{tmp}/src"], "--force", _source("videos"), 2),
    ("import-bad-label", ["import", "{tmp}/src", "--env", "pendulum"], "is not 0 or 1",
     _source("bad_label", new_project=True), 1),
    ("import-two-files-one-name", ["import", "{tmp}/src", "--env", "pendulum"], "would both import as trajectory 'a'",
     _source("dup_stems", new_project=True), 1),
    ("import-labelled-twice", ["import", "{tmp}/src", "--env", "pendulum"], "labels trajectory 'a' twice",
     _source("label_twice", new_project=True), 1),
    ("import-label-a-path", ["import", "{tmp}/src", "--env", "pendulum"], "names '../a', a path",
     _source("label_path", new_project=True), 1),
    ("import-png-50000-px", ["import", "{tmp}/src"], "declares 50000 x 50000 pixels",
     _source("huge_png", new_project=True), 1),
    ("import-png-16000-px", ["import", "{tmp}/src"], "declares 16000 x 16000 pixels",
     _source("big_png", new_project=True), 1),
    # mask
    ("mask-noise-nan", ["mask", "--noise", "nan"], "--noise must be a finite number", None, 2),
    ("mask-noise-huge", ["mask", "--noise", "1000"], "--noise must be at most 255", None, 2),
    ("mask-size-3", ["mask", "--size", "3"], "--size must be at least 8", None, 2),
    ("mask-size-huge", ["mask", "--size", "100000"], "--size must be at most 1024", None, 2),
    ("mask-crop-outside", ["mask", "--crop", "0,0,1000,1000"], "lies outside", None, 2),
    ("mask-crop-3-values", ["mask", "--crop", "1,2,3"], "--crop takes 4 comma-separated integers", None, 2),
    ("mask-threshold-300", ["mask", "--threshold", "300"], "--threshold must be in [0, 255)", None, 2),
    ("mask-hsv-out-of-range", ["mask", "--hsv-range", "0,0,0,200,255,255"], "--hsv-range 0,0,0,200,255,255 is out",
     None, 2),
    ("mask-background-300", ["mask", "--background", "0,0,300"], "--background 0,0,300 is out of range", None, 2),
    ("mask-truncated-data", ["mask", "--size", "12"], "traj_00003", _truncate("data/traj_00003.npz"), 1),
    # train
    ("train-width-100000", ["train", "--width", "100000"], "--width must be at most 1024", None, 2),
    ("train-latent-dim-100000", ["train", "--latent-dim", "100000"], "--latent-dim must be at most 16", None, 2),
    ("train-threads-negative", ["train", "--threads", "-3"], "--threads must be at least 0", None, 2),
    ("train-lr-nan", ["train", "--lr", "nan"], "--lr must be a finite number", None, 2),
    ("train-epochs-0", ["train", "--epochs", "0"], "--epochs must be at least 1", None, 2),
    ("train-seed-negative", ["train", "--seed", "-1"], "--seed must be at least 0", None, 2),
    ("train-contrast-intra-negative", ["run", "--set", "train.contrast_intra=-1"], "contrast_intra must be at least 0",
     None, 2),
    ("train-model-too-large", ["train", *TINY_TRAIN[:2], "--width", "1024", "--hidden", "60000", "--fresh"],
     "parameters allowed: lower --width or --hidden", None, 1),
    ("train-unknown-encoder", ["train", "--encoder", "nope"], "unknown encoder 'nope'", None, 2),
    ("train-device-tpu", ["train", "--device", "tpu"], "--device must be auto, cpu or cuda", None, 2),
    ("train-changed-architecture", ["train", *TINY_TRAIN[:2], "--latent-dim", "3", *TINY_TRAIN[4:]],
     "latent_dim 2 -> 3", None, 2),
    ("train-checkpoint-runs-code", ["train", *TINY_TRAIN[:-4], "--epochs", "2"], "objects other than tensors",
     _evil_checkpoint, 1),
    ("train-split-is-a-directory", ["train", *TINY_TRAIN], "is a directory, not a file", _dir_instead("split.json"),
     1),
    ("train-mask-file-missing", ["train", *TINY_TRAIN], "vmorals mask",
     lambda root, tmp: (root / "masks" / "traj_00003.npz").unlink(), 1),
    ("train-manifest-params-not-object", ["train", *TINY_TRAIN], "stages.mask.params is 3, not an object",
     _manifest_stage("mask", lambda r: {**r, "params": 3}), 1),
    # graph
    ("graph-delta-nan", ["graph", "--delta", "nan"], "--delta must be a finite number", None, 2),
    ("graph-steps-huge", ["graph", "--steps", "100000000"], "--steps must be at most 1000", None, 2),
    ("graph-subdiv-21", ["graph", "--subdiv", "21"], "--subdiv must be between 0 and 20", None, 2),
    ("graph-subdiv-times-d", ["graph", "--model", "d4", "--subdiv", "20"],
     "more cells than 64-bit cell ids can number", None, 2),
    ("graph-max-memory-0", ["graph", "--max-memory-gb", "0"], "--max-memory-gb must be positive", None, 2),
    ("graph-quantile-2", ["graph", "--lipschitz-quantile", "2"], "--lipschitz-quantile must be in (0, 1]", None, 2),
    ("graph-engine-foo", ["graph", "--engine", "foo"], "--engine must be 'vmorals' or 'cmgdb'", None, 2),
    ("graph-unknown-model", ["graph", "--model", "nosuch"], "run `vmorals train", None, 1),
    ("graph-checkpoint-runs-code", ["graph"], "objects other than tensors", _evil_checkpoint, 1),
    ("graph-checkpoint-garbage", ["graph"], "retrain with `vmorals train --model vmorals --fresh`",
     _write("models/vmorals/checkpoint.pt", b"not a checkpoint", rehash=True), 1),
    ("graph-split-wrong-types", ["graph"], "split file", _json("split.json", lambda s: {**s, "train": "abc"},
                                                                rehash=True), 1),
    ("graph-manifest-no-run-id", ["graph"], "stages.train:vmorals has no run_id",
     _manifest_stage("train:vmorals", lambda r: {k: v for k, v in r.items() if k != "run_id"}), 1),
    # roa
    ("roa-labels-from-test", ["roa", "--labels-from", "test"], "--labels-from must be 'train' or 'val'", None, 2),
    ("roa-terminals-foo", ["roa", "--terminals", "foo"], "--terminals must be attractors, data or auto", None, 2),
    ("roa-morse-graph-wrong-types", ["roa"], "Morse graph",
     _json("models/vmorals/graph/morse_graph.json", lambda m: {**m, "morse_sets": "x"}, rehash=True), 1),
    ("roa-morse-graph-is-a-directory", ["roa"], "morse_graph.json",
     _dir_instead("models/vmorals/graph/morse_graph.json"), 1),
    # score
    ("score-split-test", ["score", "--split", "test"], "--split must be val, train or all", None, 2),
    ("score-knn-k-0", ["score", "--knn-k", "0"], "--knn-k must be >= 1", None, 2),
    ("score-unknown-model", ["score", "--model", "nosuch"], "nosuch", None, 1),
    ("score-roa-wrong-types", ["score"], "regions of attraction",
     _json("models/vmorals/roa/roa.json", lambda r: {**r, "success_attractors": "all"}, rehash=True), 1),
    # export-dot
    ("export-dot-unknown-model", ["export-dot", "--model", "nosuch"], "nosuch", None, 1),
    ("export-dot-roa-is-a-directory", ["export-dot"], "roa.json", _dir_instead("models/vmorals/roa/roa.json"), 1),
    # run (validated before any stage runs)
    ("run-set-not-a-number", ["run", "--set", "train.epochs=abc"], "epochs must be an integer, got 'abc'", None, 2),
    ("run-set-unknown-stage", ["run", "--set", "nostage.x=1"], "there is no stage 'nostage' (stages: collect",
     None, 2),
    ("run-set-unknown-field", ["run", "--set", "train.nofield=1"], "preset table [train] has unknown key(s)", None, 2),
    ("run-set-nan", ["run", "--set", "graph.delta=nan"], "--delta must be a finite number", None, 2),
    ("run-set-size-3", ["run", "--set", "collect.size=3"], "preset table [collect]: --size must be at least 8",
     None, 2),
    ("run-set-malformed", ["run", "--set", "trainepochs"], "must look like stage.field=value", None, 2),
    ("run-unknown-preset", ["run", "--preset", "pendulm"], "Did you mean 'pendulum'", None, 2),
    ("run-observations-pixels", ["run", "--observations", "pixels"], "--observations must be image or state", None,
     2),
    ("run-dry-run-validates", ["run", "--dry-run", "--set", "train.lr=-1"], "--lr must be a positive number", None,
     2),
    # status (a hand-edited manifest)
    ("status-stage-is-a-string", ["status"], "stages.data is str 'hello', not a stage record",
     _manifest_stage("data", "hello"), 1),
    ("status-record-is-a-list", ["status"], "stages.mask is list", _manifest_stage("mask", [1, 2]), 1),
    ("status-upstream-wrong-type", ["status"], "stages.graph:vmorals.upstream",
     _manifest_stage("graph:vmorals", lambda r: {**r, "upstream": {"train:vmorals": 5}}), 1),
    ("status-unknown-stage-key", ["status"], "stages.nostage is not a stage of this version",
     _json("manifest.json", lambda m: {**m, "stages": {**m["stages"], "nostage": {"run_id": "x"}}}), 1),
    ("status-manifest-not-json", ["status"], "is not valid JSON", _write("manifest.json", b"{ not json"), 1),
    # the lock file (issue 35): never written through a link
    ("lock-link-mask", ["mask", "--size", "3"], "is a symbolic link, not a lock file", _lock_link, 1),
    ("lock-link-report", ["report"], "is a symbolic link, not a lock file", _lock_link, 1),
    ("collect-force-option-nan", ["collect", *TINY_COLLECT, "--force", "--controller-option", "cutoff=nan"],
     "--controller-option cutoff must be a finite number, got nan", None, 2),
    ("collect-force-option-list-inf", ["collect", *TINY_COLLECT, "--force", "--controller-option", "gains=[1, inf]"],
     "--controller-option gains[1] must be a finite number, got inf", None, 2),
    # hostile presets (issue 35): the whole file is checked before any stage, --dry-run included
    *[(f"run-preset-{name}", ["run", "--preset", "{tmp}/p.toml", "--dry-run"], expected, _preset(text),
       1 if "sb3" in name else 2)
      for name, text, expected in [
          ("train-is-5", "train = 5", "[train] must be a table of train's settings, got 5"),
          ("collect-is-a-string", 'collect = "x"', "[collect] must be a table"),
          ("train-d2-is-5", "train_d2 = 5", "[train_d2] must be a table"),
          ("train-state-is-5", "train_state = 5", "[train_state] must be a table"),
          ("graph-d2-is-a-string", 'graph_d2 = "x"', "[graph_d2] must be a table"),
          ("nested-3000-deep", "a = " + "[" * 3000 + "]" * 3000, "nests its arrays or tables too deeply"),
          ("misspelt-table", "[trian]\nepochs = 3\n", "unknown table [trian] (did you mean [train]?)"),
          ("unknown-table", "[bogus]\n", "unknown table [bogus]"),
          ("variant-key-unknown", "[graph_d2]\nsubdivv = 3\n", "preset table [graph_d2] has unknown key(s) subdivv"),
          ("variant-key-type", "[train_state]\nepochs = \"x\"\n", "[train_state]: epochs must be an integer"),
          ("model-path", '[train]\nmodel = "../x"\n', "model name '../x' is not valid"),
          ("camera-nan", '[collect]\ncamera = "{distance = nan}"\n', "bad field distance = nan"),
          ("sb3-not-a-policy", '[collect]\ncontroller = "sb3:{tmp}/p.toml"\n', "is not a stable-baselines3 model"),
          ("force-with-nan", '[collect]\nforce = true\ncontroller_options = {cutoff = nan}\n',
           "--controller-option cutoff must be a finite number"),
      ]],
    ("collect-sb3-empty", ["collect", "--controller", "sb3:"], "names no policy", None, 2),
    ("collect-env-emoji-code", ["collect", "--env", "gym:a:x:b"], "'gym:a:x:b'", None, 2),
    ("collect-env-markup", ["collect", "--env", "[bold]x[/]"], "'[bold]x[/]'", None, 1),
    # hand-edited records (issue 35): read through checked readers
    ("status-outputs-files-a-string", ["status"], "stages.data.outputs.data/traj_*.npz has files 'x'",
     _manifest_stage("data", lambda r: {**r, "outputs": {"data/traj_*.npz": {**r["outputs"]["data/traj_*.npz"],
                                                                             "files": "x"}}}), 1),
    ("status-outputs-a-number", ["status"], "stages.mask.outputs.masks/preview.png is 5",
     _manifest_stage("mask", lambda r: {**r, "outputs": {**r["outputs"], "masks/preview.png": 5}}), 1),
    ("status-indices-20-million", ["status"], "do not number its 8 files",
     _manifest_stage("data", lambda r: {**r, "outputs": {"data/traj_*.npz": {**r["outputs"]["data/traj_*.npz"],
                                                                             "indices": "0-20000000"}}}), 1),
    ("report-score-edited", ["report"], "score_val.json changed since `vmorals score` wrote it",
     _json(SCORE, lambda r: {**r, "coverage": "x"}), 1),
    ("report-score-field-removed", ["report"], "methods is not an object",
     _json(SCORE, lambda r: {k: v for k, v in r.items() if k != "methods"}, rehash=True), 1),
    ("report-score-retyped", ["report"], "trajectories or successes is not a count",
     _json(SCORE, lambda r: {**r, "trajectories": "8"}, rehash=True), 1),
    ("export-dot-passing-retyped", ["export-dot"], "labelled_by_passing is not an object",
     _json("models/vmorals/roa/roa.json", lambda r: {**r, "labelled_by_passing": 5}, rehash=True), 1),
    # odd files (issue 35)
    ("report-figure-is-a-directory", ["report"], "loss_curve.png is missing",
     _dir_instead("models/vmorals/loss_curve.png"), 1),
    ("report-html-is-a-directory", ["report"], "report.html", _mkdir("models/vmorals/report.html"), 1),
    ("roa-png-is-a-directory", ["roa"], "roa.png is a folder where `vmorals roa` writes its file",
     _mkdir("models/vmorals/roa/roa.png"), 1),
    ("graph-folder-is-a-file", ["graph"], "models/vmorals/graph is a file where vmorals keeps a folder",
     _write("models/vmorals/graph", b"x"), 1),
    ("policy-train-policies-is-a-file", ["policy", "train", "--timesteps", "10", "--eval-episodes", "0"],
     "policies", _write("policies", b"x"), 1),
    ("status-manifest-is-a-directory", ["status"], "is a directory, not a file", _dir_instead("manifest.json"), 1),
]


def _lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.strip()]


PARAMS = [pytest.param(*c, id=c[0]) for c in CASES]


@pytest.mark.parametrize("name, args, expected, setup, code", PARAMS)
def test_bad_input_is_one_line_and_changes_no_file(built, tmp_path, cli, name, args, expected, setup, code):
    root = tiny_project.copy(built, tmp_path / "proj")
    if setup is not None:
        root = setup(root, tmp_path) or root
    before = tiny_project.tree_hash(root)
    res = cli(*[a.replace("{tmp}", str(tmp_path)) for a in args], project_dir=root)
    out = res.output
    errors = [line for line in _lines(out) if line.startswith("error:")]
    assert res.exit_code != 0, out
    assert code is None or res.exit_code == code, out
    assert "Traceback" not in out and not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit)
    assert len(errors) == 1, out
    assert expected in errors[0], out
    assert "[ WARN" not in out and "[ERROR" not in out and " @ 0x" not in out, out  # no OpenCV / FFmpeg log lines
    assert len(_lines(out)) <= 2, out  # the error line, at most after the stage's opening note
    assert tiny_project.tree_hash(root) == before, f"{name} changed the project's files"
    assert not (tmp_path / "MARKER").exists(), f"{name} ran code from a file"


def test_a_mask_set_mostly_empty_stops_with_the_reason(built, tmp_path, cli):
    """`mask` whose masks come out empty (a threshold nothing passes) stops before it records anything."""
    root = tiny_project.copy(built, tmp_path / "proj")
    manifest = (root / "manifest.json").read_bytes()
    res = cli("mask", "--threshold", "254", project_dir=root)
    errors = [line for line in _lines(res.output) if line.startswith("error:")]
    assert res.exit_code == 1 and len(errors) == 1 and "masks are empty" in errors[0], res.output
    assert (root / "manifest.json").read_bytes() == manifest


def test_the_table_is_large_enough():
    commands = {p.values[1][0] for p in PARAMS}
    assert len(CASES) >= 40
    assert commands >= {"collect", "import", "mask", "train", "graph", "roa", "score", "export-dot", "run", "status"}


# ------------------------------------------------------------------------------------- issue 35
def _files(root: Path) -> dict[str, str]:
    """tree_hash without reading what is not a regular file (a FIFO would block)."""
    import hashlib
    import stat

    out = {}
    for path in sorted(root.rglob("*")):
        mode = path.lstat().st_mode
        out[str(path.relative_to(root))] = (hashlib.sha256(path.read_bytes()).hexdigest() if stat.S_ISREG(mode)
                                            else stat.filemode(mode))
    return out


@pytest.mark.parametrize("args", [["mask", "--size", "16"], ["report"]], ids=["mask", "report"])
def test_a_fifo_as_the_lock_file_is_one_line_not_a_hang(built, tmp_path, cli, args):
    import os

    root = tiny_project.copy(built, tmp_path / "proj")
    os.mkfifo(root / ".vmorals.lock")
    before = _files(root)
    res = cli(*args, project_dir=root)
    errors = [line for line in _lines(res.output) if line.startswith("error:")]
    assert res.exit_code == 1 and len(errors) == 1 and "is not a regular file" in errors[0], res.output
    assert _files(root) == before


def test_run_takes_fresh(built, tmp_path, cli):
    """`vmorals run --fresh` (issue 35, item 12): train's "pass --fresh to retrain it" works for run too."""
    root = tiny_project.copy(built, tmp_path / "proj")
    res = cli("run", "--fresh", "--dry-run", project_dir=root)
    assert res.exit_code == 0, res.output
    assert any(line.split("│")[2:4] == [" fresh ", " True  "] or ("fresh" in line and "True" in line)
               for line in res.output.splitlines()), res.output


def test_run_says_train_needs_fresh_before_any_stage(built, tmp_path, cli):
    """A preset whose [train] changes a trained model's architecture: --dry-run says train needs --fresh, and run
    stops with train's line before collect or mask run (item 12), changing nothing."""
    root = tiny_project.copy(built, tmp_path / "proj")
    res = cli("run", "--dry-run", project_dir=root)
    assert res.exit_code == 0, res.output
    assert "needs --fresh" in res.output and "pass --fresh to retrain it" in res.output
    before = {k: v for k, v in tiny_project.tree_hash(root).items() if not k.startswith(".vmorals")}
    res = cli("run", project_dir=root)
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
    assert "pass --fresh to retrain it" in res.output and "Traceback" not in res.output
    assert {k: v for k, v in tiny_project.tree_hash(root).items() if not k.startswith(".vmorals")} == before


def test_the_idp_preset_is_described_as_it_is():
    """docs/your_env.md names the cartpole [train] settings the IDP example leaves at their defaults."""
    import tomllib
    from importlib import resources

    root = Path(__file__).resolve().parents[1]
    idp = tomllib.loads((root / "examples/inverted_double_pendulum/idp.toml").read_text())
    cartpole = tomllib.loads(resources.files("vmorals_cli.presets").joinpath("cartpole.toml").read_text())
    lacking = sorted(set(cartpole["train"]) - set(idp["train"]))
    doc = (root / "docs/your_env.md").read_text()
    assert lacking == ["dyn_refit", "history_stride", "w_hold"]
    assert all(f"`{key}`" in doc for key in lacking)


INIT = '''
import numpy as np
BOX = {box}
def wide(rng, env):
    return rng.uniform(-BOX, BOX, size=2)
def huge(rng, env):
    return np.array([1e200, 0.0])
def complex_state(rng, env):
    return np.array([0.1 + 1j, 0.0])
'''


def test_an_edited_init_function_is_another_dataset(tmp_path, cli, monkeypatch):
    """The source of --init is part of the dataset's identity (issue 35, item 11), as a policy file's hash is: an
    edited box is refused as another dataset (not "resuming"), status calls the data stale, run --dry-run plans the
    collect instead of "done with these parameters"."""
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "starts35.py").write_text(INIT.format(box=0.5))
    args = ["collect", "-n", "4", "--steps", "4", "--size", "16", "--init", "starts35:wide", "--no-progress"]
    assert cli(*args).exit_code == 0
    (tmp_path / "starts35.py").write_text(INIT.format(box=2.5))
    res = cli(*args)
    assert res.exit_code == 2 and "made with other parameters" in res.output and "resuming" not in res.output
    assert "starts35.py" in res.output
    from vmorals_cli.project import Project

    assert {r["stage"]: r["state"] for r in Project(cli.project).status()}["data"] == "stale"
    res = cli("run", "--dry-run", "--set", "collect.n=4", "--set", "collect.steps=4", "--set", "collect.size=16",
              "--set", "collect.init=starts35:wide", "--set", "collect.workers=1")
    assert res.exit_code == 0 and "done with these parameters" not in res.output.split("mask")[0], res.output


@pytest.mark.parametrize("fn, expected", [("huge", "beyond 1e+06"), ("complex_state", "complex128 values")])
def test_an_init_of_complex_or_huge_values_is_refused(tmp_path, cli, monkeypatch, fn, expected):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "starts35b.py").write_text(INIT.format(box=0.5))
    res = cli("collect", "-n", "2", "--steps", "4", "--size", "16", "--init", f"starts35b:{fn}", "--no-progress")
    errors = [line for line in _lines(res.output) if line.startswith("error:")]
    assert res.exit_code == 1 and len(errors) == 1 and expected in errors[0] and "trajectory 0" in errors[0], res.output
    assert "Warning" not in res.output and "QPOS" not in res.output


@pytest.mark.parametrize("rel, args, expected", [
    ("masks/preview.png", ["report"], "preview.png is not a regular file"),
    ("data/traj_00003.npz", ["mask", "--size", "12"], "traj_00003.npz"),
    ("models/vmorals/checkpoint.pt", ["graph"], "checkpoint.pt"),
], ids=["report: a FIFO preview", "mask: a FIFO trajectory", "graph: a FIFO checkpoint"])
def test_a_fifo_in_the_project_is_one_line_not_a_hang(built, tmp_path, rel, args, expected):
    """A reader given a FIFO would wait forever, holding the lock (issue 35, item 8): in a subprocess with a time
    limit, one line."""
    import os
    import subprocess
    import sys

    root = tiny_project.copy(built, tmp_path / "proj")
    (root / rel).unlink()
    os.mkfifo(root / rel)
    before = _files(root)
    proc = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(root), *args], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1 and expected in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and _files(root) == before


def test_a_recorded_source_that_cannot_be_read_is_a_problem_not_a_traceback(built, tmp_path, cli):
    root = tiny_project.copy(built, tmp_path / "proj")
    _manifest_stage("data", lambda r: {**r, "sources": {"/proc/self/mem": "sha256:00"}})(root, tmp_path)
    res = cli("status", project_dir=root)
    assert "Traceback" not in res.output and not isinstance(res.exception, OSError), res.output
    assert "/proc/self/mem" in res.output and "cannot be read" in res.output


def test_export_dot_of_a_redone_graph_notes_the_stale_roa(built, tmp_path, cli):
    """export-dot used to draw the labels of a roa.json made from an earlier graph (issue 35, item 7)."""
    root = tiny_project.copy(built, tmp_path / "proj")
    assert cli("graph", "--subdiv", "2", "--steps", "2", project_dir=root).exit_code == 0
    res = cli("export-dot", project_dir=root)
    assert res.exit_code == 0 and "earlier graph" in res.output and "vmorals roa" in res.output, res.output


def test_a_library_warning_does_not_precede_the_error_line(tmp_path):
    """gymnasium warns that InvertedPendulum-v2 is out of date before it fails: the command prints our line alone."""
    import os
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(tmp_path / "p"), "collect", "--env",
                           "gym:InvertedPendulum-v2", "--success", "alive", "--controller", "random", "-n", "1",
                           "--steps", "2", "--size", "16", "--no-progress"], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1 and len(lines) == 1 and lines[0].startswith("error:"), proc.stderr


def test_a_damaged_shipped_manifest_is_one_line(tmp_path):
    from vmorals_cli import policies
    from vmorals_cli.errors import DataError

    for text in ("[acro\nnot toml", "x = 5\n", '[p]\nenv = 1\nsha256 = 2\nsidecar_sha256 = 3\ncommand = 4\nseed = 0\n'
                 'timesteps = 1\nsuccess_rate = 0.5\neval_episodes = 1\n'):
        (tmp_path / "shipped.toml").write_text(text)
        with pytest.raises(DataError, match="is damaged"):
            policies.shipped(tmp_path / "shipped.toml")


def test_report_removes_a_killed_reports_temporary(built, tmp_path, cli):
    root = tiny_project.copy(built, tmp_path / "proj")
    left = root / "models" / "vmorals" / ".report.html.abcd1234.tmp"
    left.write_text("half a report")
    assert cli("report", project_dir=root).exit_code == 0
    assert not left.exists() and (root / "models" / "vmorals" / "report.html").is_file()


def test_a_state_file_error_does_not_print_its_content(tmp_path, cli):
    """A state file may be a link to a file not meant to be printed (issue 35, item 10)."""
    src = tmp_path / "src"
    src.mkdir()
    (tmp_path / "secret.txt").write_text("0.1,0.2\nroot:x:0:0:secret,1\n")
    (src / "a.csv").symlink_to(tmp_path / "secret.txt")
    (src / "b.csv").write_text("0.1,0.2\n0.3,0.4\n")
    (src / "labels.csv").write_text("a,1\nb,0\n")
    res = cli("import", str(src), "--env", "pendulum", project_dir=tmp_path / "p")
    assert res.exit_code == 1 and "column 1 is not a number" in res.output and "root:x" not in res.output, res.output
