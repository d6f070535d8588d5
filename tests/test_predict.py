"""`vmorals predict` and the Python API (Predictor) on a tiny real project, and the calibration functions."""

from __future__ import annotations

import csv
import json
import threading
from pathlib import Path

import numpy as np
import pytest

import tiny_project as tp


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """16 pendulum trajectories, half of them validation (the calibration starts)."""
    from vmorals_cli import collect, graph, masking, roa, score, train
    from vmorals_cli.project import Project

    root = tmp_path_factory.mktemp("predict") / "proj"
    proj = Project(root)
    collect.run(proj, collect.CollectConfig(**{**tp.COLLECT, "n": 16}))
    masking.run(proj, masking.MaskConfig(**tp.MASK))
    train.run(proj, train.TrainConfig(**tp.TRAIN, val_fraction=0.5))
    graph.run(proj, graph.GraphConfig(**tp.GRAPH))
    roa.run(proj, roa.RoaConfig(plot=False))
    score.run(proj, score.ScoreConfig())
    return root


@pytest.fixture(scope="module")
def fresh(built) -> Path:
    """Another project of the same env and settings, another seed: the new starts."""
    from vmorals_cli import collect
    from vmorals_cli.project import Project

    root = built.parent / "fresh"
    collect.run(Project(root), collect.CollectConfig(**{**tp.COLLECT, "n": 6, "seed": 77}))
    return root


def _val(built):
    split = json.loads((built / "split.json").read_text())
    return [int(i) for i in split["val"]]


def test_predict_from_frames_gives_score_s_predictions(built):
    """The API on the raw frames of the validation trajectories: the latents train wrote and score's confusion."""
    from vmorals_cli import Predictor
    from vmorals_cli.data import load_trajectory

    p = Predictor.load(built)
    lat = np.load(built / "models/vmorals/latents.npz")
    score = json.loads((built / "models/vmorals/score/score_val.json").read_text())
    tp_ = fp = fn = tn = 0
    for i in _val(built):
        tr = load_trajectory(built / f"data/traj_{i:05d}.npz")
        ans = p.predict(tr.frames, tr.segmentation)
        z_train = lat["z0"][list(lat["traj_index"]).index(i)]
        assert np.allclose(ans.z0, z_train, atol=1e-5)
        assert ans.outcome in ("success", "failure", "undetermined")
        assert ans.basin in ("unique", "ambiguous", "outside")
        y = tr.label == 1
        tp_ += ans.success and y
        fp += ans.success and not y
        fn += (not ans.success) and y
        tn += (not ans.success) and not y
    assert score["methods"]["morse_graph"]["confusion"] == {"tp": tp_, "fp": fp, "fn": fn, "tn": tn}


def test_batch_online_and_threads_agree(built):
    from vmorals_cli import Predictor
    from vmorals_cli.data import load_trajectory

    p = Predictor.load(built)
    trs = [load_trajectory(built / f"data/traj_{i:05d}.npz") for i in _val(built)[:4]]
    frames = np.stack([t.frames for t in trs])
    seg = np.stack([t.segmentation for t in trs])
    batch = p.predict_batch(frames, seg)
    singles = [p.predict(t.frames, t.segmentation) for t in trs]
    assert [s.success for s in singles] == batch.success.tolist()
    assert np.allclose(np.array([s.z0 for s in singles]), batch.z0, atol=1e-6)
    online = p.predict_online(trs[0].frames, trs[0].segmentation)
    assert len(online) == len(trs[0].frames) - (p.span - 1)
    assert online.success[0] == singles[0].success  # step 0 of the online answer is the start's
    out: dict[int, list] = {}

    def work(k):
        out[k] = [p.predict(t.frames, t.segmentation).z0 for t in trs]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert all(np.allclose(out[k], out[0]) for k in out)


def test_api_refuses_bad_frames(built):
    from vmorals_cli import Predictor
    from vmorals_cli.errors import UsageError

    p = Predictor.load(built)
    h, w = p.frame_shape
    good = np.zeros((p.span, h, w, 3), np.uint8)
    for bad, words in ((good.astype(np.float32) * np.nan, "NaN"), (good.astype(np.int32), "uint8"),
                       (np.zeros((p.span, h + 3, w, 3), np.uint8), "do not fit"),
                       (good[: p.span - 1], "too short")):
        with pytest.raises(UsageError, match=words):
            p.predict(bad)
    with pytest.raises(UsageError, match="a batch"):
        p.predict_batch(good)
    assert p.predict(good).outcome in ("success", "failure", "undetermined")
    masks = np.zeros((p.span, p.size, p.size), bool)  # masks already: the encoder's own input
    assert p.predict(masks).basin in ("unique", "ambiguous", "outside")


def test_cli_predict_on_fresh_project_writes_outputs_and_leaves_the_model_alone(cli, built, fresh, tmp_path):
    before = tp.tree_hash(built)
    out = tmp_path / "answers.csv"
    r = cli("predict", str(fresh), "--out", str(out), "--online", "--precision", "0.9", project_dir=built)
    assert r.exit_code == 0, r.output
    assert tp.tree_hash(built) == before  # nothing in the model's project changed, no lock file either
    rows = list(csv.DictReader(out.open()))
    assert [r_["id"] for r_ in rows] == [str(i) for i in range(6)]
    assert list(rows[0])[:2] == ["id", "outcome"]
    assert {r_["outcome"] for r_ in rows} <= {"success", "failure", "undetermined"}
    summary = json.loads((tmp_path / "answers.summary.json").read_text())
    assert summary["sequences"] == 6 and summary["labelled"] == 6
    for name in ("answers.roa.png", "answers.online.csv"):
        assert (tmp_path / name).stat().st_size > 100
    online = list(csv.DictReader((tmp_path / "answers.online.csv").open()))
    assert len(online) == 6 * (tp.COLLECT["steps"] + 1 - (tp.TRAIN["history"] - 1))
    if summary.get("score"):  # both outcomes among the fresh starts
        sc = summary["score"]
        assert set(sc["methods"]) >= {"morse_graph", "majority", "logistic", "knn_5"}
        f1, iv = sc["methods"]["morse_graph"]["f1"], sc["intervals"]["f1"]["morse_graph"]
        assert iv is None or iv[0] - 1e-9 <= f1 <= iv[1] + 1e-9


def test_cli_predict_frame_folders_with_labels(cli, built, tmp_path):
    import cv2

    from vmorals_cli.data import load_trajectory

    src = tmp_path / "recordings"
    labels = []
    for i in _val(built)[:3]:
        tr = load_trajectory(built / f"data/traj_{i:05d}.npz")
        d = src / f"run{i}"
        d.mkdir(parents=True)
        for t, f in enumerate(tr.frames):
            cv2.imwrite(str(d / f"frame_{t:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        labels.append(f"run{i},{tr.label}")
    (src / "labels.csv").write_text("\n".join(labels) + "\n")
    out = tmp_path / "a.json"
    r = cli("predict", str(src), "--out", str(out), project_dir=built)
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert [p["id"] for p in data["predictions"]] == [f"run{i}" for i in _val(built)[:3]]
    assert all("label" in p for p in data["predictions"])


@pytest.mark.parametrize("case", ["missing", "inside", "size", "short", "untrained", "suffix"])
def test_cli_predict_bad_input_is_one_line_and_writes_nothing(cli, built, tmp_path, case):
    import cv2

    model, src, out = built, tmp_path / "src", tmp_path / "o.csv"
    if case == "missing":
        src = tmp_path / "nope"
    elif case == "inside":
        src, out = built, built / "o.csv"
    elif case in ("size", "short"):
        d = src / "a"
        d.mkdir(parents=True)
        n, px = (5, 24) if case == "size" else (1, 16)
        for t in range(n):
            cv2.imwrite(str(d / f"f_{t}.png"), np.zeros((px, px, 3), np.uint8))
    elif case == "untrained":
        from vmorals_cli import collect
        from vmorals_cli.project import Project

        model = tmp_path / "untrained"
        collect.run(Project(model), collect.CollectConfig(**{**tp.COLLECT, "n": 2}))
        src = built
    elif case == "suffix":
        src, out = built, tmp_path / "o.txt"
    before = tp.tree_hash(built)
    r = cli("predict", str(src), "--out", str(out), project_dir=model)
    assert r.exit_code != 0
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not out.exists() and not list(tmp_path.glob("o.*"))
    assert tp.tree_hash(built) == before


# --------------------------------------------------------------------------------------------- calibration
def test_conformal_sets_cover_at_the_asked_rate():
    from vmorals_cli.calibration import fit_calibration

    rng = np.random.default_rng(0)
    covered = []
    for rep in range(40):
        m = rng.normal(0, 3, 600)
        y = (rng.random(600) < 1 / (1 + np.exp(-m))).astype(int)
        cal = fit_calibration(m[:200], y[:200], alpha=0.1)
        s, f = cal.sets(cal.proba(m[200:]))
        covered.append(np.mean(np.where(y[200:] == 1, s, f)))
    assert 0.88 <= np.mean(covered) <= 0.95


def test_precision_mode_and_measures():
    from vmorals_cli.calibration import (bootstrap_f1, brier, cross_fitted, expected_calibration_error,
                                         fit_calibration, precision_thresholds)

    rng = np.random.default_rng(1)
    m = rng.normal(0, 4, 2000)
    y = (rng.random(2000) < 1 / (1 + np.exp(-m))).astype(int)
    cal = fit_calibration(m[:1000], y[:1000], alpha=0.1, precision=0.95)
    ds, df = cal.decided(cal.proba(m[1000:]))
    one = ds ^ df
    right = np.where(ds, y[1000:] == 1, y[1000:] == 0)[one]
    assert right.mean() >= 0.93 and 0.3 < one.mean() < 1.0
    p = 1 / (1 + np.exp(-m))
    assert expected_calibration_error(p, y) < 0.05 < expected_calibration_error(np.clip(p + 0.3, 0, 1), y)
    assert brier(p, y) < brier(np.full_like(p, 0.5), y)
    ts, tf = precision_thresholds(np.array([0.9, 0.8, 0.2]), np.array([1, 0, 0]), 0.99)
    assert ts == float("inf")  # never 99 % with one more wrong counted on 2 starts
    b = bootstrap_f1(y, {"a": p >= 0.5, "b": np.ones_like(y, bool)}, "a", reps=300)
    assert b["difference"]["b"]["verdict"] == "over"
    assert cross_fitted(m[:3], np.array([1, 0, 0]), 0.1, None) is None


def test_example_monitor_runs_in_the_loop(built):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "examples/predict_in_the_loop/monitor.py"), str(built), "--starts",
                        "1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "start 0 step" in r.stdout and "true outcome" in r.stdout


def test_background_masked_model_answers_from_frames_and_plates(tmp_path):
    """A model masked by `mask --method background` (the plates collect records): the API with each trajectory's
    plate gives the latents train wrote."""
    from vmorals_cli import Predictor, collect, graph, masking, roa, score, train
    from vmorals_cli.data import load_trajectory
    from vmorals_cli.project import Project

    root = tmp_path / "bg"
    proj = Project(root)
    collect.run(proj, collect.CollectConfig(**{**tp.COLLECT, "n": 10}))
    masking.run(proj, masking.MaskConfig(**tp.MASK, method="background"))
    train.run(proj, train.TrainConfig(**tp.TRAIN, val_fraction=0.5))
    graph.run(proj, graph.GraphConfig(**tp.GRAPH))
    roa.run(proj, roa.RoaConfig(plot=False))
    score.run(proj, score.ScoreConfig())
    p = Predictor.load(root)
    assert p.mask_method == "background"
    lat = np.load(root / "models/vmorals/latents.npz")
    for i in (0, 3):
        tr = load_trajectory(root / f"data/traj_{i:05d}.npz")
        assert tr.plate is not None
        ans = p.predict(tr.frames, plate=tr.plate)
        assert np.allclose(ans.z0, lat["z0"][list(lat["traj_index"]).index(i)], atol=1e-5)


def test_cli_mask_method_is_said_and_never_silently_replaced(cli, built, fresh, tmp_path):
    """--mask-method background masks the fresh trajectories with their plates (a real camera's masks for a model
    trained on exact ones) and the summary says so; segmentation asked for where none was recorded is one line."""
    out = tmp_path / "bg.csv"
    r = cli("predict", str(fresh), "--out", str(out), "--mask-method", "background", project_dir=built)
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "bg.summary.json").read_text())
    assert summary["masked_by"] == {"background": 6}
    assert summary["predictor"]["trained_on_masks"] == "segmentation"
    default = cli("predict", str(fresh), "--out", str(tmp_path / "d.csv"), project_dir=built)
    assert json.loads((tmp_path / "d.summary.json").read_text())["masked_by"] == {"segmentation": 6}, default.output
    with pytest.raises(Exception, match="mask method must be one of"):
        from vmorals_cli import Predictor

        Predictor.load(built, mask_method="sharpie")


def test_calibration_on_another_project(cli, built, fresh, tmp_path):
    """--calibration PROJECT: the probability and sets are fitted on another project's labelled starts (said in the
    summary); the model's own project is refused (its training trajectories fitted the model)."""
    from vmorals_cli import Predictor
    from vmorals_cli.errors import UsageError

    labels = [int(np.load(fresh / f"data/traj_{i:05d}.npz")["label"]) for i in range(6)]
    if min(labels) == max(labels):
        pytest.skip("the fresh starts are all of one outcome")
    p = Predictor.load(built, calibration=fresh)
    assert p.calibration.n == 6 and p.describe()["calibration"]["calibrated_on"] == str(fresh.resolve())
    with pytest.raises(UsageError, match="own project"):
        Predictor.load(built, calibration=built)
    r = cli("predict", str(fresh), "--out", str(tmp_path / "c.csv"), "--calibration", str(fresh), project_dir=built)
    assert r.exit_code == 0, r.output
