"""`vmorals train` under torchrun (DistributedDataParallel): 2 gloo processes on the CPU give the losses and weights
of one process with the same global batch, resume works, rank 0 alone writes and prints; the bad-input lines.

The losses of the two runs differ only by the order of float sums (each process encodes and sums its 8 rows of the
16, the gradients are averaged by an all-reduce): measured, at most 1e-6 relative over 3 epochs and 2.5e-6 on the
weights, hence rtol 1e-4 and atol 1e-4. A wrong share of the global batch's gradient is far outside it: with the
contrastive loss's gradient not scaled by the world size (model.BatchShard.gather) the dynamics loss differs by 3%
at epoch 2 and 45% at epoch 3, the weights by 0.1 (hence the large --lr and --w-contrast: they make it show).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from test_train import _cfg, make_project
from vmorals_cli.train import run

SRC = Path(__file__).resolve().parents[1] / "src"
#: The same settings as flags (the torchrun runs) and as a config (the single-process reference).
SETTINGS = dict(width=2, hidden=16, batch_size=16, history=3, threads=1, lr=0.01, w_contrast=1.0)
FLAGS = [x for k, v in SETTINGS.items() for x in (f"--{k.replace('_', '-')}", str(v))]


def torchrun(project: Path, *args: str, nproc: int = 2) -> subprocess.CompletedProcess:
    """`torchrun --standalone --nproc-per-node N -m vmorals_cli -p PROJECT train ARGS` (a free port, 1 thread each)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    for var in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(var, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "vmorals_cli", "-p", str(project), "train", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


def _checkpoint(proj) -> dict:
    return torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)


def test_two_gloo_processes_match_one_process_with_the_same_global_batch_and_resume(tmp_path):
    ref = make_project(tmp_path / "ref")
    run(ref, _cfg(epochs=3, dyn_refit=1, **SETTINGS))
    proj = make_project(tmp_path / "ddp")
    first = torchrun(proj.root, "--epochs", "2", *FLAGS)
    assert first.returncode == 0, first.stderr[-3000:]
    assert _checkpoint(proj)["epoch"] == 2
    # every rank resumes from the same checkpoint; then rank 0 alone refits LD (the others wait)
    res = torchrun(proj.root, "--epochs", "3", "--dyn-refit", "1", *FLAGS)
    assert res.returncode == 0, res.stderr[-3000:]
    # rank 0 alone prints: one table, no progress bar or line from rank 1
    assert res.stdout.count("global batch 16 = 8 per process") == 1 and "rank 1" not in res.stderr
    assert res.stderr.count("epoch 3/3") == 1 and "epoch 2/3" not in res.stderr  # resumed after epoch 2

    want, got = _checkpoint(ref), _checkpoint(proj)
    assert [r["epoch"] for r in got["history"]] == [1, 2, 3]
    assert [r.get("world_size") for r in got["history"]] == [2, 2, 2] and "world_size" not in want["history"][0]
    for a, b in zip(want["history"], got["history"]):
        for part in ("train", "val"):
            for k, v in a[part].items():
                np.testing.assert_allclose(b[part][k], v, rtol=1e-4, err_msg=f"epoch {a['epoch']} {part} {k}")
    for k, v in want["state"]["model"].items():
        torch.testing.assert_close(got["state"]["model"][k], v, rtol=0, atol=1e-4)
    # the refit LD of rank 0 is the one-process refit's (same joint networks, same fixed latents)
    assert got["refit"]["settings"] == want["refit"]["settings"] and len(got["refit"]["history"]) == 1
    for k, v in want["refit"]["dynamics"].items():
        torch.testing.assert_close(got["refit"]["dynamics"][k], v, rtol=0, atol=1e-4)
    assert proj.record("train:vmorals")["figures"]["refit_epochs"] == 1
    # losses.csv (6 significant digits) holds the same numbers
    rows = lambda p: [r.split(",")[:8] for r in (p.model_dir("vmorals") / "losses.csv").read_text().splitlines()]  # noqa: E731
    np.testing.assert_allclose(np.array([r[2:] for r in rows(proj)[1:]], float),
                               np.array([r[2:] for r in rows(ref)[1:]], float), rtol=1e-4)
    # the record and the checkpoint say how it ran
    rec = proj.record("train:vmorals")
    engine = {"backend": "gloo", "world_size": 2, "global_batch": 16, "batch_per_process": 8}
    assert rec["params"]["ddp"] is True and rec["params"]["batch_size"] == 16
    assert rec["distributed"] == engine and got["distributed"] == engine
    assert "distributed" not in ref.record("train:vmorals") and ref.record("train:vmorals")["params"]["ddp"] is False
    names = sorted(p.name for p in proj.model_dir("vmorals").iterdir())
    assert names == sorted(p.name for p in ref.model_dir("vmorals").iterdir())  # no temporaries, no rank-1 files
    assert json.loads(proj.split_path.read_text()) == json.loads(ref.split_path.read_text())


# --------------------------------------------------------------------------------------------------- bad input
TORCHRUN_ENV = {"RANK": "0", "LOCAL_RANK": "0"}


@pytest.mark.parametrize(
    "env, args, text",
    [
        ({}, ["--ddp"], "launch it with `torchrun --nproc-per-node N -m vmorals_cli train"),
        ({"WORLD_SIZE": "2"}, ["--batch-size", "15"], "--batch-size 15 is the global batch: it must be divisible by "
                                                      "the 2 processes"),
        ({"WORLD_SIZE": "1"}, ["--ddp-backend", "nccl", "--device", "cpu"], "--ddp-backend nccl needs CUDA"),
        ({}, ["--ddp-backend", "mpi"], "--ddp-backend must be auto, gloo or nccl"),
    ],
)
def test_ddp_bad_input_one_line(cli, monkeypatch, env, args, text):
    make_project(cli.project, n=4)
    for k, v in ({**TORCHRUN_ENV, **env} if env else {}).items():
        monkeypatch.setenv(k, v)
    res = cli("train", "--epochs", "1", "--width", "2", "--hidden", "16", "--history", "3", *args)
    assert res.exit_code == 2, res.output
    assert text in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not cli.project.joinpath("models").exists()


def test_only_train_runs_under_torchrun(cli, monkeypatch):
    for k, v in {**TORCHRUN_ENV, "WORLD_SIZE": "2"}.items():
        monkeypatch.setenv(k, v)
    res = cli("status")
    assert res.exit_code == 2 and "only `vmorals train` runs under torchrun" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
