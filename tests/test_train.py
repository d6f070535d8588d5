"""`vmorals train`: end to end on tiny synthetic masks/states, resume, the split, balanced batches, bad input."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from vmorals_cli.artifacts import load_latent_dynamics, load_model
from vmorals_cli.callbacks import Callbacks
from vmorals_cli.data import Trajectory, save_masks, save_trajectory
from vmorals_cli.dataset import balanced_batches
from vmorals_cli.errors import UsageError
from vmorals_cli.fileio import file_hash
from vmorals_cli.project import Project
from vmorals_cli.split import make_split
from vmorals_cli.train import TrainConfig, run

S, T = 16, 12
FAST = ["--epochs", "1", "--width", "2", "--hidden", "16", "--batch-size", "16", "--history", "3"]


def _blob(label: int, rng: np.random.Generator) -> np.ndarray:
    """A disc that moves right (success) or left (failure) from a random start."""
    x, y = rng.uniform(0.3, 0.7, size=2) * S
    v = (1 if label else -1) * S / (3 * T)
    yy, xx = np.mgrid[0:S, 0:S]
    out = np.zeros((T, S, S), np.uint8)
    for t in range(T):
        out[t] = (xx - x - v * t) ** 2 + (yy - y) ** 2 < (S / 5) ** 2
    return out


def make_project(root, n: int = 8, labels=None, length: int = T) -> Project:
    """What collect + mask would write: trajectory files, mask files and their manifest records."""
    rng = np.random.default_rng(0)
    proj = Project(root).ensure()
    labels = labels if labels is not None else [i % 2 for i in range(n)]
    for i, lab in enumerate(labels):
        states = np.cumsum(rng.normal(size=(length, 2)) + (0.3 if lab else -0.3), axis=0)
        frames = np.zeros((length, 4, 4, 3), np.uint8)
        save_trajectory(proj.traj_path(i), Trajectory(frames, states, np.zeros((length, 1)), lab, i, f"traj_{i:05d}"))
        save_masks(proj.mask_path(i), _blob(lab, rng)[:length], lab)
    proj.start("data").finish(outputs=[proj.traj_path(i) for i in range(len(labels))])
    proj.start("mask").finish(outputs=[proj.mask_path(i) for i in range(len(labels))], upstream=["data"])
    return proj


def _cfg(**kw) -> TrainConfig:
    base = dict(epochs=1, width=2, hidden=16, batch_size=16, history=3)
    base.update(kw)
    return TrainConfig(**base)


class Hooks(Callbacks):
    """The training hooks of a test: ``on_batch(epoch, traj_ids)`` and ``on_epoch_end(epoch, row)`` as functions."""

    def __init__(self, on_batch=None, on_epoch_end=None):
        self._on_batch, self._on_epoch_end = on_batch, on_epoch_end

    def on_batch(self, epoch, traj_ids):
        if self._on_batch:
            self._on_batch(epoch, traj_ids)

    def on_epoch_end(self, epoch, row):
        return self._on_epoch_end(epoch, row) if self._on_epoch_end else None


# ------------------------------------------------------------------------------------------- end to end (CLI)
def test_train_end_to_end_cli(cli):
    proj = make_project(cli.project)
    res = cli("train", "--latent-dim", "2", *FAST)
    assert res.exit_code == 0, res.output
    assert "val_recon" in res.stdout
    mdir = proj.model_dir("vmorals")
    for name in ("checkpoint.pt", "losses.csv", "loss_curve.png", "recon_preview.png", "latents.npz"):
        assert (mdir / name).stat().st_size > 0, name
    rec = proj.record("train:vmorals")
    assert rec["params"]["latent_dim"] == 2 and rec["params"]["history"] == 3
    assert rec["upstream"] == {"mask": proj.record("mask")["run_id"]}
    assert np.isfinite(rec["figures"]["val_recon"]) and rec["figures"]["epochs"] == 1
    # latents.npz as CONTRACTS.md says: every stack (k = h-1 .. T-1) of every trajectory
    lat = np.load(mdir / "latents.npz")
    n_stacks = 8 * (T - 2)
    assert lat["z"].shape == (n_stacks, 2) and lat["z"].dtype == np.float32
    assert lat["traj"].shape == lat["k"].shape == (n_stacks,)
    assert lat["k"].min() == 2 and lat["k"].max() == T - 1
    assert lat["z0"].shape == lat["zT"].shape == (8, 2)
    assert list(lat["traj_index"]) == list(range(8)) and list(lat["traj_label"]) == [i % 2 for i in range(8)]
    first = (lat["traj"] == 5) & (lat["k"] == 2)
    np.testing.assert_array_equal(lat["z0"][5], lat["z"][first][0])
    # the latents are what the stored model gives, and the dynamics load for the graph stage
    net, meta = load_model(proj, "vmorals")
    from vmorals_cli.data import load_masks

    masks, _ = load_masks(proj.mask_path(5))
    with torch.no_grad():
        z0 = net.encode(torch.from_numpy(masks[:3][None, None].astype(np.float32)))
    np.testing.assert_allclose(z0.numpy()[0], lat["z0"][5], atol=1e-5)
    ld = load_latent_dynamics(proj, "vmorals")
    assert not ld.training
    out = ld(torch.zeros(5, 2))
    assert out.shape == (5, 2) and out.dtype == torch.float32 and out.abs().max() <= 1
    # the split is stored and shown by status
    split = json.loads(proj.split_path.read_text())
    assert sorted(split["train"] + split["val"]) == list(range(8)) and len(split["val"]) == 2
    assert "2 validation" in cli("status").stdout


def test_morals_on_states(cli):
    proj = make_project(cli.project, n=6)
    res = cli("train", "--observations", "state", "--epochs", "2", "--batch-size", "16", "--width", "8")
    assert res.exit_code == 0, res.output
    mdir = proj.model_dir("morals")
    lat = np.load(mdir / "latents.npz")
    assert lat["z"].shape == (6 * T, 3)  # h = 1: one latent per state
    assert lat["k"].min() == 0
    net, meta = load_model(proj, "morals")
    mean, std = meta["norm"]
    states = np.concatenate([np.load(proj.traj_path(i))["states"] for i in json.loads(proj.split_path.read_text())["train"]])
    np.testing.assert_allclose(mean, states.mean(axis=0), rtol=1e-6)
    assert meta["config"]["history"] == 1 and meta["config"]["observations"] == "state"
    rec = proj.record("train:morals")
    assert rec["upstream"] == {"data": proj.record("data")["run_id"]}
    assert (mdir / "recon_preview.png").exists()


# -------------------------------------------------------------------------------------------- split & batches
def test_make_split_stratified_seeded():
    labels = {i: int(i < 30) for i in range(100)}
    a, b = make_split(labels, 0.2, 3), make_split(labels, 0.2, 3)
    assert a == b
    assert set(a["train"]).isdisjoint(a["val"]) and sorted(a["train"] + a["val"]) == list(range(100))
    assert sum(labels[i] for i in a["val"]) == 6 and len(a["val"]) == 20
    assert make_split(labels, 0.2, 4)["val"] != a["val"]


def test_balanced_batches_half_each_class():
    g = np.arange(100)
    lab = (g < 10).astype(np.int64)  # 10 % success
    batches = balanced_batches(g, lab, 20, np.random.default_rng(0))
    assert len(batches) == 5
    for b in batches:
        assert lab[b].sum() == 10 and b.size == 20
    assert len(set(np.concatenate(batches)[lab[np.concatenate(batches)] == 0])) == 50  # no failure pair twice


def test_no_validation_trajectory_in_any_training_batch(tmp_path):
    proj = make_project(tmp_path / "p", n=10)
    seen: list[np.ndarray] = []
    run(proj, _cfg(epochs=2), Hooks(on_batch=lambda ep, traj: seen.append(traj.copy())))
    split = json.loads(proj.split_path.read_text())
    used = set(np.concatenate(seen).tolist())
    assert used and used.isdisjoint(split["val"])
    assert used == set(split["train"])
    labels = {int(k): v for k, v in split["labels"].items()}
    for traj in seen:  # class-balanced: half success, half failure
        assert sum(labels[int(t)] for t in traj) == len(traj) // 2


def test_stored_split_is_reused_and_guarded(cli):
    make_project(cli.project)
    assert cli("train", *FAST, "--val-fraction", "0.25").exit_code == 0
    before = cli.project.joinpath("split.json").read_text()
    res = cli("train", *FAST, "--val-fraction", "0.5")
    assert res.exit_code == 2 and "--resplit" in res.stderr and "Traceback" not in res.output
    # another seed for the model reuses the stored split
    res = cli("train", *FAST, "--seed", "7", "--model", "other")
    assert res.exit_code == 0, res.output
    assert cli.project.joinpath("split.json").read_text() == before


# ------------------------------------------------------------------------------------------------------ resume
def _weights(proj: Project, model: str = "vmorals") -> dict[str, torch.Tensor]:
    ck = torch.load(proj.model_dir(model) / "checkpoint.pt", weights_only=False)
    return ck["state"]["model"]


def test_resume_after_interrupt_matches_uninterrupted(tmp_path):
    ref = make_project(tmp_path / "ref")
    run(ref, _cfg(epochs=2))

    proj = make_project(tmp_path / "p")

    def interrupt(epoch, row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(proj, _cfg(epochs=2), Hooks(on_epoch_end=interrupt))
    assert proj.record("train:vmorals") is None  # nothing claimed
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["epoch"] == 1 and len(ck["history"]) == 1

    epochs_run: list[int] = []
    rec = run(proj, _cfg(epochs=2), Hooks(on_batch=lambda ep, t: epochs_run.append(ep)))
    assert set(epochs_run) == {2}  # continued at epoch 2
    assert rec["figures"]["epochs"] == 2
    for k, v in _weights(ref).items():
        torch.testing.assert_close(_weights(proj)[k], v)
    rows = [r for r in (proj.model_dir("vmorals") / "losses.csv").read_text().splitlines()[1:]]
    assert [r.split(",")[0] for r in rows] == ["1", "1", "2", "2"]


def test_on_epoch_end_false_stops_after_the_checkpoint_and_is_recorded(tmp_path):
    proj = make_project(tmp_path / "p")
    rec = run(proj, _cfg(epochs=3), Hooks(on_epoch_end=lambda epoch, row: epoch != 1))
    assert rec["figures"]["epochs"] == 1 and "callback" in rec["figures"]["stopped"]
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["epoch"] == 1
    epochs_run: list[int] = []
    rec = run(proj, _cfg(epochs=3), Hooks(on_batch=lambda ep, t: epochs_run.append(ep)))  # the same run continues
    assert sorted(set(epochs_run)) == [2, 3] and "stopped" not in rec["figures"]


def test_a_checkpoint_from_before_the_encoder_name_resumes_another_encoder_does_not(tmp_path):
    proj = make_project(tmp_path / "p")
    run(proj, _cfg(epochs=1))
    path = proj.model_dir("vmorals") / "checkpoint.pt"
    ck = torch.load(path, weights_only=False)
    assert ck["config"]["encoder"] == ck["spec"]["encoder"] == "conv3d"
    del ck["config"]["encoder"], ck["spec"]["encoder"]  # as an older version wrote it
    torch.save(ck, path)
    manifest = proj.load_manifest()  # ... and recorded it (a stage refuses a file changed since its record)
    manifest["stages"]["train:vmorals"]["outputs"][proj.relpath(path)] = file_hash(path)
    proj.save_manifest(manifest)
    net, meta = load_model(proj, "vmorals")
    assert net.spec.encoder == "conv3d"
    rec = run(proj, _cfg(epochs=2))
    assert rec["figures"]["epochs"] == 2
    ck = torch.load(path, weights_only=False)
    ck["config"]["encoder"] = "toy"
    torch.save(ck, path)
    with pytest.raises(UsageError, match="encoder toy -> conv3d"):
        run(proj, _cfg(epochs=3))


def test_config_check_does_not_change_the_config_and_resolved_fills_the_defaults(tmp_path):
    cfg = TrainConfig(observations="state", history=3)
    before = dataclasses.asdict(cfg)
    cfg.check()
    res = cfg.resolved()
    assert dataclasses.asdict(cfg) == before
    assert (res.model, res.history, res.encoder) == ("morals", 1, "mlp")
    img = TrainConfig().resolved()
    assert (img.model, img.history, img.encoder) == ("vmorals", 3, "conv3d")
    assert TrainConfig(model="m", encoder="mlp").resolved().encoder == "mlp"
    with pytest.raises(UsageError, match="unknown encoder 'nope' .*conv3d, mlp"):
        TrainConfig(encoder="nope").check()
    with pytest.raises(UsageError, match=r"--val-fraction must be in \[0, 1\), got 1.5"):
        TrainConfig(val_fraction=1.5).check()
    # the stage records the resolved config
    proj = make_project(tmp_path / "p", n=6)
    cfg = _cfg(observations="state", width=8)
    rec = run(proj, cfg)
    assert rec["params"] == dataclasses.asdict(cfg.resolved()) and cfg.model == ""


def test_extend_finished_run_and_refuse_changed_architecture(cli):
    proj = make_project(cli.project)
    assert cli("train", *FAST).exit_code == 0
    w1 = _weights(proj)
    assert cli("train", *FAST).exit_code == 0  # same epochs: nothing to train, weights unchanged
    for k, v in w1.items():
        torch.testing.assert_close(_weights(proj)[k], v)
    res = cli("train", *FAST[2:], "--epochs", "2")
    assert res.exit_code == 0, res.output
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["epoch"] == 2 and [r["epoch"] for r in ck["history"]] == [1, 2]
    res = cli("train", *FAST, "--latent-dim", "4")
    assert res.exit_code == 2 and "--fresh" in res.stderr and "latent_dim 3 -> 4" in res.stderr
    assert cli("train", *FAST, "--latent-dim", "4", "--fresh").exit_code == 0


# --------------------------------------------------------------------------------------------------- bad input
def test_train_before_mask(cli):
    res = cli("train", *FAST)
    assert res.exit_code != 0 and "vmorals mask" in res.stderr and "Traceback" not in res.output


@pytest.mark.parametrize(
    "args, text",
    [
        (["--history", "12"], "--history 12"),
        (["--latent-dim", "0"], "--latent-dim must be at least 1"),
        (["--observations", "pixels"], "--observations must be image or state"),
        (["--device", "tpu"], "--device must be"),
        (["--history-stride", "0"], "--history-stride must be at least 1"),
        (["--history-stride", "6"], "--history 3 at --history-stride 6"),  # spans 11 frames, + τ: T = 12 < 13
    ],
)
def test_bad_options_one_line(cli, args, text):
    make_project(cli.project, n=4)
    res = cli("train", *FAST, *args)
    assert res.exit_code == 2, res.output
    assert text in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not cli.project.joinpath("models").exists()


def test_single_class_dataset(cli):
    make_project(cli.project, labels=[1, 1, 1, 1])
    res = cli("train", *FAST)
    assert res.exit_code == 1 and "contrastive loss" in res.stderr and "both" in res.stderr


def test_unreadable_checkpoint(cli):
    proj = make_project(cli.project, n=4)
    ck = proj.model_dir("vmorals") / "checkpoint.pt"
    ck.parent.mkdir(parents=True)
    ck.write_bytes(b"not a checkpoint")
    res = cli("train", *FAST)
    assert res.exit_code == 1 and "unreadable" in res.stderr and "--fresh" in res.stderr
    assert ck.read_bytes() == b"not a checkpoint"  # nothing lost


def test_nan_loss_keeps_last_good_checkpoint(cli):
    proj = make_project(cli.project, n=4)
    assert cli("train", *FAST).exit_code == 0
    ck = proj.model_dir("vmorals") / "checkpoint.pt"
    good = ck.read_bytes()
    res = cli("train", *FAST[2:], "--epochs", "3", "--lr", "1e30")
    assert res.exit_code == 1
    assert "not finite" in res.stderr or "loss became" in res.stderr
    assert "checkpoint (epoch 1) is kept" in res.stderr
    assert ck.read_bytes() == good


def test_dyn_refit_fits_ld_on_the_final_latents_beside_the_joint_networks(tmp_path):
    def ld_state(net):
        return {k: v.clone() for k, v in net.dynamics.state_dict().items()}

    proj = make_project(tmp_path / "p")
    rec = run(proj, _cfg(epochs=1, tau=2, dyn_refit=2))
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["refit"]["settings"]["epochs"] == 2 and len(ck["refit"]["history"]) == 2
    assert rec["figures"]["refit_epochs"] == 2 and rec["figures"]["refit_outcome"] > 0
    assert ck["refit"]["settings"]["clip"] == 1.0 and all(r["grad_norm_max"] > 0 for r in ck["refit"]["history"])
    kept = [r for r in ck["refit"]["history"] if r["kept"]]  # the epoch of the lowest total training loss
    assert len(kept) == 1 and kept[0]["total"] == min(r["total"] for r in ck["refit"]["history"])
    assert rec["figures"]["refit_kept_epoch"] == kept[0]["epoch"]
    joint = {k[len("dynamics."):]: v for k, v in ck["state"]["model"].items() if k.startswith("dynamics.")}
    net, _ = load_model(proj, "vmorals")
    refit = ld_state(net)
    assert any(not torch.equal(refit[k], joint[k]) for k in joint)  # the graph reads the refit LD
    for k, v in ck["refit"]["dynamics"].items():
        torch.testing.assert_close(refit[k], v)
    # the same command again reuses the stored refit
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2))
    ck2 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck2["refit"]["seconds"] == ck["refit"]["seconds"]
    # extending trains on from the joint networks, not the refit LD: the same as a 2-epoch run from scratch
    run(proj, _cfg(epochs=2, tau=2, dyn_refit=2))
    ref = make_project(tmp_path / "ref")
    run(ref, _cfg(epochs=2, tau=2, dyn_refit=2))
    for k, v in _weights(ref).items():
        torch.testing.assert_close(_weights(proj)[k], v)
    torch.testing.assert_close(ld_state(load_model(proj, "vmorals")[0]), ld_state(load_model(ref, "vmorals")[0]))
    # turned off, the refit is dropped from the checkpoint: the graph reads the joint LD again
    run(proj, _cfg(epochs=2, tau=2, dyn_refit=0))
    ck3 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert "refit" not in ck3
    joint3 = {k[len("dynamics."):]: v for k, v in ck3["state"]["model"].items() if k.startswith("dynamics.")}
    for k, v in ld_state(load_model(proj, "vmorals")[0]).items():
        torch.testing.assert_close(v, joint3[k])


def test_the_refit_clips_the_gradient_norm_and_records_it():
    """One step of the refit from the same LD: without a clip the update is the full gradient's; with a clip below
    the gradient's norm the weights move less, and the recorded norm is the one before clipping."""
    from vmorals_cli.dynamics_fit import RefitData, refit_dynamics
    from vmorals_cli.model import LatentDynamics

    torch.manual_seed(0)
    ld = LatentDynamics(2, hidden=8, layers=1)
    z = torch.rand(6, 2).numpy() * 2 - 1
    rd = RefitData(z=z, rows=np.arange(4), targets=np.arange(1, 5)[:, None], steps=np.array([2, 1, 1, 0]),
                   labels=np.array([1, 1, 0, 0]), finals=np.array([4, 5]), final_labels=np.array([1, 0]))
    before = {k: v.clone() for k, v in ld.state_dict().items()}
    moved = {}
    for clip in (None, 1e-12):
        out, hist = refit_dynamics(ld, rd, 1, 0, 0.01, 1.0, 0.0, 1.0, batch=8, clip=clip)
        moved[clip] = sum(float((out.state_dict()[k] - v).abs().sum()) for k, v in before.items())
        assert hist[0]["grad_norm_max"] > 1e-6  # the norm before the clip
    # Adam's first step is about lr per weight whatever the gradient's scale, unless it is under Adam's eps (1e-8):
    # clipped to 1e-12 the weights barely move
    assert moved[1e-12] < 0.01 * moved[None]
    assert all(torch.equal(ld.state_dict()[k], v) for k, v in before.items())  # the original LD is not changed


def test_the_cosine_refit_schedule_takes_the_rate_from_lr_towards_zero():
    """refit_schedule = "cosine": the first step at the full rate, falling monotonically to nearly 0 at the last step
    (constant keeps it); a refit under it is not the constant one, and an unknown schedule is refused."""
    from vmorals_cli.dynamics_fit import RefitData, refit_dynamics, refit_rate

    rates = [refit_rate(0.01, i, 100, "cosine") for i in range(100)]
    assert rates[0] == 0.01 and rates[50] == pytest.approx(0.005)
    assert all(a > b for a, b in zip(rates, rates[1:])) and 0 < rates[-1] < 1e-5
    assert {refit_rate(0.01, i, 100, "constant") for i in range(100)} == {0.01}
    from vmorals_cli.model import LatentDynamics

    torch.manual_seed(0)
    ld = LatentDynamics(2, hidden=8, layers=1)
    z = torch.rand(20, 2).numpy() * 2 - 1
    rd = RefitData(z=z, rows=np.arange(16), targets=np.arange(1, 17)[:, None], steps=np.ones(16, np.int64),
                   labels=np.arange(16) % 2, finals=np.array([18, 19]), final_labels=np.array([1, 0]))
    out = {s: refit_dynamics(ld, rd, 2, 0, 0.01, 1.0, 0.0, 1.0, batch=8, schedule=s)[0].state_dict()
           for s in ("constant", "cosine")}
    assert any(not torch.equal(out["cosine"][k], v) for k, v in out["constant"].items())
    with pytest.raises(ValueError, match="unknown refit schedule 'linear'"):
        refit_dynamics(ld, rd, 1, 0, 0.01, 1.0, 0.0, 1.0, batch=8, schedule="linear")


def test_refit_data_indexes_next_rollout_and_last_stacks():
    from vmorals_cli.dataset import PairData
    from vmorals_cli.dynamics_fit import refit_data
    from vmorals_cli.train import all_stacks

    arrays = [np.zeros((9, 2), np.float32), np.zeros((7, 2), np.float32)]
    data = PairData([0, 1], arrays, [1, 0], "state", 2)  # h = 2: stacks end at frames 1..8 and 10..15
    g_all = all_stacks(data)
    z = np.arange(g_all.size, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    train_g = data.pair_index([0, 1], 2 * 2)  # τ = 2, m = 2
    rd = refit_data(data, z, g_all, train_g, tau=2, rollout=2)
    frame = g_all  # the frame of each latent row
    assert np.array_equal(frame[rd.rows], train_g)
    assert np.array_equal(frame[rd.targets[:, 0]], train_g + 2) and np.array_equal(frame[rd.targets[:, 1]], train_g + 4)
    last = np.where(train_g < 9, 8, 15)
    end = train_g + 2 * rd.steps
    assert np.all(last - end < 2) and np.all(end <= last)
    assert np.array_equal(rd.labels, np.where(train_g < 9, 1, 0))
    assert list(frame[rd.finals]) == [8, 15] and list(rd.final_labels) == [1, 0]
    assert list(train_g[rd.starts]) == [1, 10]  # each trajectory's earliest training sample, trajectory by trajectory


def test_progress_is_0_at_each_trajectory_first_stack_and_1_at_its_last():
    from vmorals_cli.dataset import PairData

    arrays = [np.zeros((9, 2), np.float32), np.zeros((5, 2), np.float32), np.zeros((2, 2), np.float32)]
    data = PairData([0, 1, 2], arrays, [1, 0, 1], "state", 2)  # h = 2: stacks end at frames 1..8, 10..13, 15
    p = data.progress(np.array([1, 8, 10, 11, 13, 15]))
    np.testing.assert_allclose(p, [0.0, 1.0, 0.0, 1 / 3, 1.0, 0.0], atol=1e-7)
    assert p.dtype == np.float32


def test_outcome_loss_is_the_distance_to_the_nearest_last_latent_of_the_outcome():
    from vmorals_cli.dynamics_fit import outcome_loss

    finals = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    final_labels = torch.tensor([1, 1, 0])
    z_end = torch.tensor([[0.9, 0.1], [0.0, 0.8], [0.0, 0.9]], requires_grad=True)
    labels = torch.tensor([1, 0, 1])  # the third sample ends near a failure's last latent but is a success
    loss = outcome_loss(z_end, labels, finals, final_labels)
    expected = ((0.1**2 + 0.1**2) + 0.2**2 + (0.0**2 + 0.9**2)) / 3 / 2  # nearest of its own outcome only
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert float(z_end.grad[2, 1]) > 0  # pulled away from the failure point, toward the success ones


def test_hold_loss_follows_ld_from_the_last_latents_and_measures_each_step():
    """LD a fixed shift: the k-th step of it from a final latent lies k·shift away from the outcome's set, so the
    term is the mean over the J steps of those squared distances (per dimension); with LD the identity it is 0."""
    from vmorals_cli.dynamics_fit import hold_loss

    finals = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    final_labels = torch.tensor([1, 0])

    def shift(z):
        return z + torch.tensor([0.1, 0.0])

    loss = hold_loss(shift, finals, final_labels, finals, final_labels, steps=3)
    expected = sum((0.1 * j) ** 2 for j in (1, 2, 3)) / 3 / 2  # both points, each k·0.1 off along x
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    assert float(hold_loss(lambda z: z, finals, final_labels, finals, final_labels, steps=5)) == 0.0
    # a step that carries the success point onto the failure one counts as far from the success set
    swap = hold_loss(lambda z: z.flip(0), finals, final_labels, finals, final_labels, steps=1)
    assert float(swap) == pytest.approx(1.0, rel=1e-5)


def test_the_hold_term_makes_a_leaking_final_set_invariant():
    """LD that carries the failure's last latent away: with --w-hold the refit pulls LD's flow from the failure
    finals back onto them (the hold term falls); without it the history's hold term is 0."""
    from vmorals_cli.dynamics_fit import RefitData, hold_loss, refit_dynamics
    from vmorals_cli.model import LatentDynamics

    torch.manual_seed(0)
    ld = LatentDynamics(2, hidden=16, layers=1)
    z = np.array([[0.5, 0.5], [0.6, 0.5], [-0.5, -0.5], [-0.6, -0.5]], np.float32)
    rd = RefitData(z=z, rows=np.array([1, 3]), targets=np.array([[0], [2]]), steps=np.array([1, 1]),
                   labels=np.array([1, 0]), finals=np.array([0, 2]), final_labels=np.array([1, 0]))
    fin, lab = torch.from_numpy(z[[0, 2]]), torch.tensor([1, 0])
    _, plain = refit_dynamics(ld, rd, 3, 0, 0.01, 1.0, 0.0, 1.0, batch=8)
    assert plain[0]["hold"] == 0.0
    out, hist = refit_dynamics(ld, rd, 60, 0, 0.01, 1.0, 0.0, 1.0, batch=8, w_hold=1.0, hold_steps=4)
    with torch.no_grad():
        before = float(hold_loss(ld, fin, lab, fin, lab, 4))
        after = float(hold_loss(out, fin, lab, fin, lab, 4))
    assert hist[0]["hold"] > 0 and after < 0.2 * before


def test_the_hold_term_is_in_the_refit_settings_only_when_on(tmp_path):
    """--w-hold changes the refit's settings (so a stored refit without it is redone, the joint networks kept);
    off, the settings are those of the refits made before the term existed (so those are reused)."""
    proj = make_project(tmp_path / "p")
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2))
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert "w_hold" not in ck["refit"]["settings"] and "hold_steps" not in ck["refit"]["settings"]
    rec = run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, w_hold=1.0, hold_steps=3))
    ck2 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck2["refit"]["settings"]["w_hold"] == 1.0 and ck2["refit"]["settings"]["hold_steps"] == 3
    assert rec["figures"]["refit_hold"] > 0 and all(r["hold"] > 0 for r in ck2["refit"]["history"])
    for k, v in ck["state"]["model"].items():  # the joint networks are not retrained
        torch.testing.assert_close(ck2["state"]["model"][k], v)


def test_a_strided_stack_holds_every_s_th_mask_and_the_first_stack_ends_at_lead():
    from vmorals_cli.dataset import PairData
    from vmorals_cli.train import all_stacks

    arrays = [np.arange(10, dtype=np.uint8)[:, None, None] * np.ones((1, 2, 2), np.uint8),
              np.arange(100, 107, dtype=np.uint8)[:, None, None] * np.ones((1, 2, 2), np.uint8)]
    data = PairData([0, 1], arrays, [1, 0], "image", 3, stride=2)  # stacks of masks k-4, k-2, k
    assert data.lead == 4
    assert list(data.stack_index(0)) == [4, 5, 6, 7, 8, 9] and list(data.stack_index(1)) == [14, 15, 16]
    assert list(data.pair_index([0, 1], 2)) == [4, 5, 6, 7, 14]  # k + τ stays in the trajectory
    x = data.batch(np.array([4, 9, 16]))
    assert x.shape == (3, 1, 3, 2, 2)
    assert x[:, 0, :, 0, 0].tolist() == [[0, 2, 4], [5, 7, 9], [102, 104, 106]]
    np.testing.assert_allclose(data.progress(np.array([4, 9, 14, 16])), [0, 1, 0, 1])
    assert all_stacks(data).size == 9
    flat = PairData([0], [np.zeros((5, 2), np.float32)], [1], "state", 1, stride=2)
    assert flat.stride == 1 and flat.lead == 0  # a state is one sample: no stack to stride


def test_history_stride_encodes_every_s_th_mask_and_is_part_of_the_architecture(tmp_path):
    """The latents start at the first whole stack (k = (h-1)s) and z0 is the encoding of masks 0, s, 2s; a model
    trained at one stride is not resumed at another."""
    from vmorals_cli.data import load_masks

    proj = make_project(tmp_path / "p")
    rec = run(proj, _cfg(history_stride=2))
    assert rec["params"]["history_stride"] == 2
    lat = np.load(proj.model_dir("vmorals") / "latents.npz")
    assert lat["k"][lat["traj"] == 0].tolist() == list(range(4, T))
    net, _ = load_model(proj, "vmorals")
    masks, _ = load_masks(proj.mask_path(0))
    with torch.no_grad():
        z0 = net.encode(torch.from_numpy(masks[[0, 2, 4]][None, None].astype(np.float32))).numpy()
        z0_consecutive = net.encode(torch.from_numpy(masks[[2, 3, 4]][None, None].astype(np.float32))).numpy()
    np.testing.assert_allclose(lat["z0"][0], z0[0], atol=1e-5)
    assert not np.allclose(lat["z0"][0], z0_consecutive[0], atol=1e-5)
    with pytest.raises(UsageError, match="history_stride 2 -> 1"):
        run(proj, _cfg(history_stride=1))


def test_a_checkpoint_from_before_history_stride_resumes_as_stride_1(tmp_path):
    proj = make_project(tmp_path / "p")
    run(proj, _cfg())
    path = proj.model_dir("vmorals") / "checkpoint.pt"
    ck = torch.load(path, weights_only=False)
    del ck["config"]["history_stride"]
    torch.save(ck, path)
    rec = run(proj, _cfg(epochs=2))
    assert rec["figures"]["epochs"] == 2


def test_the_loss_options_reach_the_training_and_are_recorded(tmp_path):
    """contrast_intra = 0 trains without the within-class pull (a lower contrastive term on the same first batches)
    and recon_rollout decodes the rollout (another recon_pred); both are in the record, so `vmorals run` retrains
    when one changes."""
    import csv

    def first(proj, **kw):
        rec = run(proj, _cfg(epochs=1, tau=2, rollout=2, seed=3, **kw))
        with open(proj.model_dir("vmorals") / "losses.csv") as fh:
            row = next(r for r in csv.DictReader(fh) if r["split"] == "train")
        return rec, {k: float(row[k]) for k in ("contrast", "recon_pred")}

    rec0, base = first(make_project(tmp_path / "a"))
    rec1, inter = first(make_project(tmp_path / "b"), contrast_intra=0.0)
    rec2, rolled = first(make_project(tmp_path / "c"), recon_rollout=True)
    rec3, ramped = first(make_project(tmp_path / "d"), intra_ramp=True)
    assert inter["contrast"] < ramped["contrast"] < base["contrast"]
    assert rec3["params"]["intra_ramp"] is True
    assert inter["contrast"] < base["contrast"]
    assert rolled["recon_pred"] != pytest.approx(base["recon_pred"], rel=1e-6)
    assert rec1["params"]["contrast_intra"] == 0.0 and rec0["params"]["contrast_intra"] == 1.0
    assert rec2["params"]["recon_rollout"] is True and rec0["params"]["recon_rollout"] is False


class _Shift(torch.nn.Module):
    """LD that moves every latent by +0.5 along z1."""

    def forward(self, z):
        return z + torch.tensor([0.5, 0.0])


def test_starts_home_counts_the_training_starts_ld_carries_to_their_own_outcome():
    """Each start rolled its n steps and classed by the nearest last latent: of the four starts two end nearer their
    own outcome's last latent; the samples that are not starts do not count."""
    from vmorals_cli.dynamics_fit import RefitData, starts_home

    z = np.array([[0.0, 0], [-0.9, 0], [-0.6, 0], [-0.8, 0], [1.0, 0], [-1.0, 0], [0.9, 0]], np.float32)
    # samples 0-3 start trajectories (labels 1, 0, 0, 1; 1, 0, 2, 1 steps), sample 4 (row 6) is a later one
    rd = RefitData(z=z, rows=np.array([0, 1, 2, 3, 6]), targets=np.zeros((5, 1), np.int64),
                   steps=np.array([1, 0, 2, 1, 0]), labels=np.array([1, 0, 0, 1, 0]), finals=np.array([4, 5]),
                   final_labels=np.array([1, 0]), starts=np.array([0, 1, 2, 3]))
    # 0 -> 0.5 (success: home); -0.9 stays (failure: home); -0.6 -> 0.4 (a failure at the success end); -0.8 -> -0.3
    assert starts_home(_Shift(), rd) == 0.5
    rd.starts = np.array([0, 1])
    assert starts_home(_Shift(), rd) == 1.0


def test_refit_keep_starts_keeps_the_epoch_carrying_most_starts_home():
    """--refit-keep starts: every epoch's fraction in the history, the kept epoch the one with the most (ties to the
    lower total) and the LD returned that epoch's; keep=loss keeps the lowest total and has no fraction; an unknown
    rule is refused."""
    from vmorals_cli.dynamics_fit import RefitData, refit_dynamics, starts_home
    from vmorals_cli.model import LatentDynamics

    torch.manual_seed(5)  # a draw where the fraction moves between epochs
    ld = LatentDynamics(2, hidden=8, layers=1)
    z = torch.rand(40, 2).numpy() * 2 - 1
    rows = np.arange(36)
    rd = RefitData(z=z, rows=rows, targets=(rows + 1)[:, None], steps=np.tile([3, 2, 1, 0], 9),
                   labels=np.repeat(np.arange(9) % 2, 4), finals=np.array([38, 39]), final_labels=np.array([1, 0]),
                   starts=np.arange(0, 36, 4))
    out, hist = refit_dynamics(ld, rd, 8, 0, 0.05, 1.0, 0.0, 1.0, batch=8, keep="starts")
    home = [r["starts_home"] for r in hist]
    kept = [r for r in hist if r["kept"]]
    assert len(kept) == 1 and kept[0]["starts_home"] == max(home)
    assert kept[0]["total"] == min(r["total"] for r in hist if r["starts_home"] == max(home))
    assert starts_home(out, rd) == max(home)
    _, by_loss = refit_dynamics(ld, rd, 8, 0, 0.05, 1.0, 0.0, 1.0, batch=8)
    assert "starts_home" not in by_loss[0]
    kept_loss = [r for r in by_loss if r["kept"]][0]
    assert kept_loss["total"] == min(r["total"] for r in by_loss)
    # the same epochs (the rule only picks among them): here the rules keep different ones
    assert [r["total"] for r in by_loss] == [r["total"] for r in hist] and kept_loss["epoch"] != kept[0]["epoch"]
    with pytest.raises(ValueError, match="unknown refit keep rule 'last'"):
        refit_dynamics(ld, rd, 1, 0, 0.01, 1.0, 0.0, 1.0, batch=8, keep="last")


def test_the_refit_keep_rule_is_in_the_refit_settings(tmp_path):
    """A refit kept by the other rule is redone (the joint networks kept); an unknown rule is refused."""
    proj = make_project(tmp_path / "p")
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, refit_keep="loss"))
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["refit"]["settings"]["kept"] == "the epoch of the lowest total"
    assert "starts_home" not in ck["refit"]["history"][0]
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, refit_keep="starts"))
    ck2 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck2["refit"]["settings"]["kept"] == "the epoch carrying the most training starts home"
    assert 0.0 <= ck2["refit"]["history"][0]["starts_home"] <= 1.0
    for k, v in ck["state"]["model"].items():  # the joint networks are not retrained
        torch.testing.assert_close(ck2["state"]["model"][k], v)
    with pytest.raises(UsageError, match="--refit-keep must be loss or starts, got 'last'"):
        _cfg(refit_keep="last").check()


def test_the_refit_schedule_is_in_the_refit_settings_only_when_not_constant(tmp_path):
    """A constant-rate refit has the settings of the refits made before refit_schedule (so those are reused);
    cosine is in them, so the refit is redone (the joint networks kept); an unknown schedule is refused."""
    proj = make_project(tmp_path / "p")
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2))
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert "schedule" not in ck["refit"]["settings"]
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, refit_schedule="cosine"))
    ck2 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck2["refit"]["settings"]["schedule"] == "cosine"
    assert any(not torch.equal(ck2["refit"]["dynamics"][k], v) for k, v in ck["refit"]["dynamics"].items())
    for k, v in ck["state"]["model"].items():  # the joint networks are not retrained
        torch.testing.assert_close(ck2["state"]["model"][k], v)
    with pytest.raises(UsageError, match="refit_schedule must be constant or cosine, got 'step'"):
        _cfg(refit_schedule="step").check()


def test_the_refit_learning_rate_is_its_own_only_when_set(tmp_path):
    """--refit-lr 0 (the default) refits at --lr, so the refits made before the option keep their settings (and are
    reused); a rate of its own is in the settings (the refit is redone, the joint networks kept)."""
    proj = make_project(tmp_path / "p")
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, lr=1e-3))
    ck = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck["refit"]["settings"]["lr"] == 1e-3
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, lr=1e-3))
    again = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert again["refit"]["seconds"] == ck["refit"]["seconds"]  # reused, not redone
    run(proj, _cfg(epochs=1, tau=2, dyn_refit=2, lr=1e-3, refit_lr=1e-4))
    ck2 = torch.load(proj.model_dir("vmorals") / "checkpoint.pt", weights_only=False)
    assert ck2["refit"]["settings"]["lr"] == 1e-4
    # redone at the new rate: LD's weights move (not the refit's seconds, which a tiny refit can repeat to 0.01 s)
    assert any(not torch.equal(ck2["refit"]["dynamics"][k], v) for k, v in ck["refit"]["dynamics"].items())
    for k, v in ck["state"]["model"].items():  # the joint networks are not retrained
        torch.testing.assert_close(ck2["state"]["model"][k], v)


def test_the_progress_lines_fit_80_columns(tmp_path):
    """The epoch and refit lines on an 80-column console: whole (the counts, the time and every loss term shown, no
    ellipsis), also for a double-digit epoch of a few hundred batches."""
    import io

    from rich.console import Console

    from vmorals_cli.callbacks import RichCallbacks

    console = Console(width=80, file=io.StringIO(), force_terminal=False, color_system=None)
    cb = RichCallbacks(console)
    run(make_project(tmp_path / "p"), _cfg(epochs=1, tau=2, dyn_refit=1, w_hold=1.0), cb)
    with cb.task("epoch 10/15", total=250, status="") as task:  # the widest usual line
        task.advance(250, status="loss 1.2345 rec 0.6789 dyn 0.0123 con 1.0000")
    lines = [ln for ln in console.file.getvalue().splitlines() if ln.startswith(("epoch", "LD refit"))]
    assert [ln.split()[0] for ln in lines] == ["epoch", "LD", "epoch"]
    for ln in lines:
        assert len(ln) <= 80 and "…" not in ln, ln
        assert ln.split()[-1][0].isdigit()  # the last loss value, whole
    assert " 250/250 0:00:0" in lines[-1] and "con 1.0000" in lines[-1]
    assert all(k in lines[0] for k in ("loss ", "rec ", "dyn ", "con ")) and "hold " in lines[1]
