"""A small real project (collect -> mask -> train -> graph -> roa -> score through the library), built once per test
module and copied per test: the safety and bad-input tests run commands against real files."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

#: The tiny settings (tests/test_e2e.py's TINY, smaller): 8 pendulum trajectories of 11 frames at 16 px.
COLLECT = dict(n=8, steps=10, size=16, workers=1)
MASK = dict(size=16)
TRAIN = dict(epochs=1, history=2, latent_dim=2, width=4, hidden=16, batch_size=16, threads=1, preview=2)
GRAPH = dict(subdiv=3, steps=2)


def build(root: Path, upto: str = "score") -> Path:
    """Run the stages up to ``upto`` (collect, mask, train, graph, roa, score) into ``root``; returns ``root``."""
    from vmorals_cli import collect, graph, masking, roa, score, train
    from vmorals_cli.project import Project

    proj = Project(root)
    steps = [
        ("collect", lambda: collect.run(proj, collect.CollectConfig(**COLLECT))),
        ("mask", lambda: masking.run(proj, masking.MaskConfig(**MASK))),
        ("train", lambda: train.run(proj, train.TrainConfig(**TRAIN))),
        ("graph", lambda: graph.run(proj, graph.GraphConfig(**GRAPH))),
        ("roa", lambda: roa.run(proj, roa.RoaConfig(plot=False))),
        ("score", lambda: score.run(proj, score.ScoreConfig())),
    ]
    for name, step in steps:
        step()
        if name == upto:
            break
    return root


def copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def tree_hash(root: Path) -> dict[str, str]:
    """{relative path: sha256} of every file under ``root`` (a folder is listed with its kind)."""
    out: dict[str, str] = {}
    if not root.exists():
        return out
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def rehash(root: Path) -> None:
    """Record the current content of the project's files in its manifest, as a project folder handed over whole
    (tampered files and a manifest that agrees with them) would come: the hash checks then pass, what follows is
    tested."""
    import json

    from vmorals_cli.fileio import file_hash

    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    for rec in manifest["stages"].values():
        for section in ("inputs", "outputs"):
            for rel, value in (rec.get(section) or {}).items():
                if isinstance(value, str) and value.startswith("sha256:") and (root / rel).is_file():
                    rec[section][rel] = file_hash(root / rel)
    path.write_text(json.dumps(manifest, indent=2))
