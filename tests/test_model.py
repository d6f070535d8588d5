"""The networks' shapes and ranges, and the losses on hand-made tensors with known values."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F
import numpy as np

from torch import nn

from vmorals_cli import model as model_mod
from vmorals_cli.errors import UsageError
from vmorals_cli.model import (
    DEFAULT_ENCODERS,
    LatentDynamics,
    ModelSpec,
    build_model,
    contrastive_loss,
    pair_losses,
    register_encoder,
    rollout_to,
    spec_from_dict,
)


def _spec(**kw) -> ModelSpec:
    base = dict(observations="image", latent_dim=3, history=4, size=16, state_dim=0, width=4, hidden=16, dyn_layers=1)
    base.update(kw)
    base.setdefault("encoder", DEFAULT_ENCODERS[base["observations"]])
    return ModelSpec(**base)


@pytest.mark.parametrize("size", [16, 32, 64])
def test_conv_autoencoder_shapes_and_ranges(size):
    torch.manual_seed(0)
    model = build_model(_spec(size=size))
    x = (torch.rand(3, 1, 4, size, size) > 0.7).float()
    z = model.encode(x)
    assert z.shape == (3, 3)
    assert z.abs().max() <= 1.0
    out = model.decode(z)
    assert out.shape == x.shape
    assert 0.0 < float(out.min()) and float(out.max()) < 1.0
    assert model.dynamics(z).shape == (3, 3)


@pytest.mark.parametrize("history,size", [(1, 16), (3, 32), (5, 8)])
def test_conv_layers_run_as_2d_convolutions_equal_torchs_3d_layers(history, size):
    """Each Conv3d / ConvTranspose3d runs as a 2D convolution of its own weights (time folded into the channels):
    outputs and gradients equal those of torch's 3D layers called as they are, and the parameters stay 3D."""
    torch.manual_seed(1)
    model = build_model(_spec(history=history, size=size))
    enc, dec = model.encoder, model.decoder
    assert all(m.weight.dim() == 5 for m in [*enc.conv, *dec.deconv] if hasattr(m, "weight"))
    x = torch.rand(4, 1, history, size, size)

    def run(fast: bool):
        model.zero_grad()
        if fast:
            z = enc(x)
            out = dec(z)
        else:
            z = torch.tanh(enc.head(enc.conv(x)))
            out = dec.deconv(dec.head(z).view(z.shape[0], *dec.in_shape))
        (out.square().mean() + z.sum()).backward()
        return z.detach(), out.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    z2, out2, g2 = run(True)
    z3, out3, g3 = run(False)
    assert out2.shape == x.shape
    torch.testing.assert_close(z2, z3, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out2, out3, rtol=1e-5, atol=1e-6)
    assert len(g2) == len(g3) > 0
    for a, b in zip(g2, g3):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_mlp_model_for_states():
    model = build_model(_spec(observations="state", history=1, size=0, state_dim=5))
    x = torch.randn(7, 5)
    z = model.encode(x)
    assert z.shape == (7, 3) and z.abs().max() <= 1.0
    assert model.decode(z).shape == (7, 5)
    # state reconstruction error is the MSE of the decoder's (linear) output
    assert torch.isclose(model.recon_error(z, x), F.mse_loss(model.decode(z), x))


def test_spec_of_an_old_checkpoint_without_encoder_gets_the_default():
    old = {k: v for k, v in dataclasses.asdict(_spec()).items() if k != "encoder"}
    assert spec_from_dict(old) == _spec(encoder="conv3d")
    state = _spec(observations="state", history=1, size=0, state_dim=5)
    old_state = {k: v for k, v in dataclasses.asdict(state).items() if k != "encoder"}
    assert spec_from_dict(old_state).encoder == "mlp"
    assert spec_from_dict(dataclasses.asdict(_spec(encoder="mlp", observations="state"))).encoder == "mlp"


def test_unknown_encoder_is_refused_with_the_known_ones():
    with pytest.raises(UsageError, match="unknown encoder 'nope' \\(known: conv3d, mlp\\)") as err:
        build_model(_spec(encoder="nope"))
    assert len(str(err.value).splitlines()) == 1


class _ToyEncoder(nn.Module):
    def __init__(self, spec):
        super().__init__()
        self.lin = nn.Linear(spec.history * spec.size * spec.size, spec.latent_dim)

    def forward(self, x):
        return torch.tanh(self.lin(x.flatten(1)))


class _ToyDecoder(nn.Module):
    def __init__(self, spec):
        super().__init__()
        self.shape = (1, spec.history, spec.size, spec.size)
        self.lin = nn.Linear(spec.latent_dim, spec.history * spec.size * spec.size)

    def forward(self, z):
        return self.lin(z).view(z.shape[0], *self.shape)


def test_a_registered_encoder_builds_and_trains(monkeypatch):
    monkeypatch.setattr(model_mod, "ENCODERS", dict(model_mod.ENCODERS))  # the registration ends with the test
    register_encoder("toy", _ToyEncoder, _ToyDecoder)
    model = build_model(_spec(encoder="toy"))
    assert isinstance(model.encoder, _ToyEncoder) and isinstance(model.decoder, _ToyDecoder)
    x = (torch.rand(4, 1, 4, 16, 16) > 0.8).float()
    t = pair_losses(model, x, x, torch.tensor([1, 0, 1, 0]), (1.0, 1.0, 1.0, 1.0), 1.0)
    t["total"].backward()
    assert model.decode(model.encode(x)).shape == x.shape
    assert model.encoder.lin.weight.grad is not None


def test_latent_dynamics_tanh_output():
    ld = LatentDynamics(2, hidden=8, layers=2)
    with torch.no_grad():
        for p in ld.parameters():
            p.fill_(10.0)
    out = ld(torch.ones(4, 2))
    assert out.shape == (4, 2) and out.abs().max() <= 1.0


def test_latent_dim_below_one_is_refused():
    with pytest.raises(ValueError):
        build_model(_spec(latent_dim=0))


def test_contrastive_zero_when_classes_tight_and_farther_than_margin():
    z = torch.tensor([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
    y = torch.tensor([1, 1, 0, 0])
    assert float(contrastive_loss(z, y, margin=1.0)) == pytest.approx(0.0, abs=1e-6)
    # a margin beyond the classes' squared distance (4) makes the inter-class hinge bite: 5 - 4 = 1
    assert float(contrastive_loss(z, y, margin=5.0)) == pytest.approx(1.0, abs=1e-5)


def test_contrastive_known_values():
    # inter: one (pos, neg) pair at squared distance 0.25 -> hinge 1 - 0.25 = 0.75
    z = torch.tensor([[0.0, 0.0], [0.5, 0.0]])
    assert float(contrastive_loss(z, torch.tensor([1, 0]), 1.0)) == pytest.approx(0.75, abs=1e-5)
    # intra: two positives at squared distance 1 (mean over i != j = 1), two negatives far away and tight
    z = torch.tensor([[0.0, 0.0], [0.0, 1.0], [5.0, 5.0], [5.0, 5.0]])
    assert float(contrastive_loss(z, torch.tensor([1, 1, 0, 0]), 1.0)) == pytest.approx(1.0, abs=1e-5)
    # one class only: the intra term alone (squared distances 4, 4 and 16 over 3 pairs -> 8)
    z = torch.tensor([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    assert float(contrastive_loss(z, torch.tensor([0, 0, 0]), 1.0)) == pytest.approx(8.0, abs=1e-4)


def test_contrastive_intra_share_scales_the_within_class_pull_only():
    # two positives at squared distance 1 (pull 1), a negative at squared distance 0.25 from the first (hinge 0.75)
    # and 1.25 from the second (hinge 0): inter = 0.75 / 2
    z = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.5, 0.0]])
    y = torch.tensor([1, 1, 0])
    assert float(contrastive_loss(z, y, 1.0)) == pytest.approx(0.375 + 1.0, abs=1e-5)
    assert float(contrastive_loss(z, y, 1.0, intra=0.0)) == pytest.approx(0.375, abs=1e-5)  # MORALS: inter only
    assert float(contrastive_loss(z, y, 1.0, intra=0.5)) == pytest.approx(0.375 + 0.5, abs=1e-5)


def test_contrastive_pull_weights_each_within_class_pair_by_its_two_weights():
    z = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.0, 3.0], [5.0, 5.0], [5.0, 6.0]])
    y = torch.tensor([1, 1, 1, 0, 0])
    assert float(contrastive_loss(z, y, 1.0, pull=torch.ones(5))) == pytest.approx(float(contrastive_loss(z, y, 1.0)))
    assert float(contrastive_loss(z, y, 1.0, pull=torch.zeros(5))) == pytest.approx(
        float(contrastive_loss(z, y, 1.0, intra=0.0)), abs=1e-6)
    # only the pair (0, 1) of the positives pulled, at weight 0.5 * 1: 2 * 0.5 * 1 / (3 * 2); the negatives not at all
    w = torch.tensor([0.5, 1.0, 0.0, 0.0, 1.0])
    assert float(contrastive_loss(z, y, 1.0, pull=w)) == pytest.approx(1.0 / 6.0, abs=1e-6)


def test_contrastive_is_a_mean_not_a_sum():
    """Repeating the same configuration (two tight clusters too close together) keeps the loss the same."""
    z = torch.tensor([[0.0, 0.0], [0.3, 0.0]])
    y = torch.tensor([1, 0])
    small = contrastive_loss(z, y, 1.0)
    big = contrastive_loss(z.repeat(8, 1), y.repeat(8), 1.0)
    assert float(big) == pytest.approx(float(small), abs=1e-5)


def _model_and_pair(seed: int):
    """A model and one batch of (stack, next stack, label) of random masks, all drawn after ``manual_seed(seed)``."""
    torch.manual_seed(seed)
    model = build_model(_spec())
    x = (torch.rand(4, 1, 4, 16, 16) > 0.8).float()
    xn = (torch.rand(4, 1, 4, 16, 16) > 0.8).float()
    return model, x, xn, torch.tensor([1, 0, 1, 0])


def test_pair_losses_weighted_total_and_terms():
    model, x, xn, y = _model_and_pair(1)
    w = (0.5, 2.0, 3.0, 0.25)
    t = pair_losses(model, x, xn, y, w, margin=1.0)
    z, zn = model.encode(x), model.encode(xn)
    zp = model.dynamics(z)
    assert float(t["recon"]) == pytest.approx(float(F.binary_cross_entropy(model.decode(z), x)), rel=1e-4)
    assert float(t["recon_pred"]) == pytest.approx(float(F.binary_cross_entropy(model.decode(zp), xn)), rel=1e-4)
    assert float(t["dynamics"]) == pytest.approx(float(F.mse_loss(zp, zn)), rel=1e-4)
    expected = 0.5 * t["recon"] + 2.0 * t["dynamics"] + 3.0 * t["recon_pred"] + 0.25 * t["contrast"]
    assert float(t["total"]) == pytest.approx(float(expected), rel=1e-5)
    t["total"].backward()
    assert all(p.grad is not None for p in model.encoder.parameters())


def test_rollout_dynamics_term_is_the_mean_over_the_rollout():
    torch.manual_seed(2)
    model = build_model(_spec())
    stacks = [(torch.rand(4, 1, 4, 16, 16) > 0.8).float() for _ in range(4)]  # x_k, x_k+τ, x_k+2τ, x_k+3τ
    y = torch.tensor([1, 0, 1, 0])
    t = pair_losses(model, stacks[0], stacks[1], y, (1.0, 1.0, 1.0, 1.0), 1.0, stacks[2:])
    z = [model.encode(s) for s in stacks]
    roll, errs = z[0], []
    for j in range(1, 4):
        roll = model.dynamics(roll)
        errs.append(float(F.mse_loss(roll, z[j])))
    assert float(t["dynamics"]) == pytest.approx(sum(errs) / 3, rel=1e-4)
    # without the extra stacks it is the paper's one-step term
    one = pair_losses(model, stacks[0], stacks[1], y, (1.0, 1.0, 1.0, 1.0), 1.0)
    assert float(one["dynamics"]) == pytest.approx(errs[0], rel=1e-4)


def test_recon_rollout_decodes_every_rollout_step_against_its_stack():
    torch.manual_seed(4)
    model = build_model(_spec())
    stacks = [(torch.rand(4, 1, 4, 16, 16) > p).float() for p in (0.8, 0.9, 0.5, 0.1)]  # unlike BCEs per step
    y = torch.tensor([1, 0, 1, 0])
    w = (1.0, 1.0, 2.0, 0.1)
    t = pair_losses(model, stacks[0], stacks[1], y, w, 1.0, stacks[2:], recon_rollout=True)
    roll, errs = model.encode(stacks[0]), []
    for j in range(1, 4):
        roll = model.dynamics(roll)
        errs.append(float(F.binary_cross_entropy(model.decode(roll), stacks[j])))
    assert float(t["recon_pred"]) == pytest.approx(sum(errs) / 3, rel=1e-4)
    assert abs(errs[0] - sum(errs) / 3) > 1e-3  # the later steps do count (and the tolerance above tells them)
    # off (the paper's term): the first step only, whatever the rollout; the other terms are unchanged
    off = pair_losses(model, stacks[0], stacks[1], y, w, 1.0, stacks[2:])
    assert float(off["recon_pred"]) == pytest.approx(errs[0], rel=1e-4)
    for k in ("recon", "dynamics", "contrast"):
        assert float(off[k]) == pytest.approx(float(t[k]), rel=1e-6)
    t["total"].backward()
    assert all(p.grad is not None for p in model.dynamics.parameters())


def test_denoise_term_fits_ld_from_perturbed_latents_and_leaves_the_encoder_alone():
    model, x, xn, y = _model_and_pair(3)
    w = (1.0, 2.0, 1.0, 0.1)
    off = pair_losses(model, x, xn, y, w, 1.0)
    assert float(off["denoise"]) == 0.0
    state = torch.get_rng_state()
    t = pair_losses(model, x, xn, y, w, 1.0, noise=0.05)
    torch.set_rng_state(state)
    z, zn = model.encode(x), model.encode(xn)  # the encoder draws no random numbers (no dropout)
    torch.set_rng_state(state)
    eps = torch.randn_like(z)
    expected = F.mse_loss(model.dynamics(z + 0.05 * eps), zn)
    assert float(t["denoise"]) == pytest.approx(float(expected), rel=1e-4)
    assert float(t["total"]) == pytest.approx(float(off["total"] + 2.0 * t["denoise"]), rel=1e-5)
    # the term trains LD only: its gradient reaches no encoder weight
    model.zero_grad()
    t["denoise"].backward()
    assert all(p.grad is None or float(p.grad.abs().max()) == 0.0 for p in model.encoder.parameters())
    assert any(p.grad is not None and float(p.grad.abs().max()) > 0 for p in model.dynamics.parameters())


def test_rollout_to_iterates_each_row_its_own_number_of_steps():
    torch.manual_seed(4)
    ld = torch.nn.Linear(3, 3)
    z = torch.randn(5, 3)
    steps = torch.tensor([0, 1, 4, 2, 7])
    out = rollout_to(ld, z, steps)
    for i in range(5):
        w = z[i : i + 1]
        for _ in range(int(steps[i])):
            w = ld(w)
        assert torch.allclose(out[i : i + 1], w, atol=1e-6), i


def test_pair_data_ends_reach_the_last_stack_on_the_tau_lattice():
    from vmorals_cli.dataset import PairData

    arrays = [np.zeros((7, 2), np.float32), np.zeros((10, 2), np.float32)]
    data = PairData([3, 8], arrays, [1, 0], "state", 1)
    g = data.pair_index([3, 8], 2)  # trajectory 3: k = 0..4 (frames 0..4); trajectory 8: k = 0..7 (frames 7..14)
    steps, g_end = data.ends(g, 2)
    last = np.where(g < 7, 6, 16)
    assert np.all(g_end <= last) and np.all(g_end > last - 2)  # the last frame k + n·2 reaches
    assert np.all(g_end == g + 2 * steps) and np.all(steps >= 1)
    assert list(steps[:5]) == [3, 2, 2, 1, 1] and g_end[0] == 6 and g_end[1] == 5
