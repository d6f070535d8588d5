"""The project directory, its manifest, atomic writes and staleness."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from vmorals_cli.errors import DataError, ManifestError, MissingStageError, ResourceError
from vmorals_cli.fileio import atomic_path, atomic_save_npz, atomic_write_json, file_hash, load_npz
from vmorals_cli.project import Project


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "a.json"
    atomic_write_json(target, {"x": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert json.loads(target.read_text()) == {"x": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]  # no temporary left behind


def test_npz_round_trip_and_truncation(tmp_path):
    path = tmp_path / "t.npz"
    atomic_save_npz(path, a=np.arange(1000), b=np.float64(2.5))
    d = load_npz(path, ("a", "b"))
    assert d["a"].sum() == 499500 and float(d["b"]) == 2.5
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(DataError, match="corrupt or truncated"):
        load_npz(path)
    with pytest.raises(DataError, match="lacks c"):
        atomic_save_npz(path, a=np.zeros(2))
        load_npz(path, ("a", "c"))


def test_stage_records_and_staleness(tmp_path):
    proj = Project(tmp_path / "p")
    with pytest.raises(MissingStageError, match="run `vmorals collect` or `vmorals import` first"):
        proj.require("data")
    out = proj.data_dir / "traj_00000.npz"
    atomic_save_npz(out, x=np.zeros(3))
    rec = proj.start("data", params={"n": 1}).finish(outputs=[out], figures={"trajectories": 1})
    assert proj.require("data")["run_id"] == rec["run_id"]
    assert rec["outputs"]["data/traj_*.npz"]["files"] == 1
    m = proj.mask_path(0)
    atomic_save_npz(m, masks=np.zeros((1, 2, 2), np.uint8))
    proj.start("mask", params={}).finish(outputs=[m], upstream=["data"])
    assert proj.state_of("mask") == "done"
    with pytest.raises(MissingStageError, match="vmorals train"):
        proj.require("train", "vmorals")
    # re-running the upstream stage with other parameters makes the downstream stage stale
    proj.start("data", params={"n": 2}).finish(outputs=[out])
    assert proj.state_of("mask") == "stale"
    assert {r["stage"]: r["state"] for r in proj.status()}["train:vmorals"] == "missing"
    # the same parameters and outputs give the same run id: downstream stays fresh
    proj.start("mask", params={}).finish(outputs=[m], upstream=["data"])
    assert proj.state_of("mask") == "done"
    proj.start("data", params={"n": 2}).finish(outputs=[out])
    assert proj.state_of("mask") == "done"


def test_invalid_manifest_is_a_one_line_error(tmp_path):
    proj = Project(tmp_path)
    proj.manifest_path.write_text("{not json")
    with pytest.raises(ManifestError, match="not valid JSON"):
        proj.load_manifest()
    proj.manifest_path.write_text("[1, 2]")
    with pytest.raises(ManifestError, match="no 'stages'"):
        proj.load_manifest()


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_project(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    with pytest.raises(ResourceError, match="not writable"):
        Project(ro).ensure()


def test_unwritable_project_file_in_the_way(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ResourceError, match="cannot create project directory"):
        Project(blocker / "proj").ensure()


def test_file_hash_changes_with_content(tmp_path):
    p = tmp_path / "f"
    p.write_text("a")
    h1 = file_hash(p)
    p.write_text("b")
    assert h1 != file_hash(p) and h1.startswith("sha256:")


def test_trajectory_indices_ignore_temporaries(tmp_path):
    proj = Project(tmp_path)
    for i in (3, 1):
        atomic_save_npz(proj.traj_path(i), x=np.zeros(1))
    (proj.data_dir / ".traj_00002.npz.abc.tmp").write_bytes(b"partial")
    assert proj.trajectory_indices() == [1, 3]


def test_atomic_files_get_usual_permissions(tmp_path):
    import stat

    path = atomic_write_json(tmp_path / "m.json", {})
    mode = stat.S_IMODE(path.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
