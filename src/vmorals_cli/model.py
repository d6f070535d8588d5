"""The networks and losses of V-MORALS (images) and MORALS (states).

* :class:`ConvEncoder` -- 3D convolutions over a stack of ``h`` binary masks, input ``(B, 1, h, S, S)``: the first
  spans the stack in time (kernel (h, 4, 4)); each halves the spatial size (stride (1, 2, 2)) until the map is at
  most 4 px wide; then a linear layer and ``tanh``, so ``z`` lies in ``[-1, 1]^d``.
* :class:`ConvDecoder` -- the mirror image: linear layer, 3D transposed convolutions that double the spatial size
  (the last restores the h frames), and a sigmoid (the network computes logits; :meth:`LatentModel.decode` applies the sigmoid, the BCE is taken on
  the logits for numerical stability -- the same function).
* :class:`MLPEncoder` / :class:`MLPDecoder` -- MORALS: MLPs over the normalised true state (tanh latent, linear
  output).
* :class:`LatentDynamics` -- MLP in the latent space with a ``tanh`` output.

The encoder/decoder pair is chosen by name (``ModelSpec.encoder``) from :data:`ENCODERS`: "conv3d" (the default
for images) and "mlp" (the default for states); :func:`register_encoder` adds one in-process, a plugin registers a
pair in the entry point group ``vmorals.encoders``. Each class is constructed as ``cls(spec)``; the encoder maps a batch of samples to ``(B, d)`` in ``[-1, 1]``, the decoder ``(B, d)`` back to the
samples' shape (logits for images).

Losses (paper eqs. 1-5): reconstruction BCE (MSE for states), latent dynamics MSE, reconstruction-of-prediction
BCE (MSE for states), and the contrastive loss of eq. 4 -- **with means instead of the paper's sums** (each of its
three terms is averaged over its pairs, as the reference code does), so that its weight λ4 does not scale with the
batch size. Every torch import of vmorals goes through this module, ``train`` and ``train_plots``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .errors import PluginError, ResourceError, UsageError

__all__ = [
    "ModelSpec",
    "ConvEncoder",
    "ConvDecoder",
    "MLPEncoder",
    "MLPDecoder",
    "LatentDynamics",
    "LatentModel",
    "ENCODERS",
    "DEFAULT_ENCODERS",
    "encoder_or_default",
    "register_encoder",
    "encoder_classes",
    "build_model",
    "spec_from_dict",
    "parameter_count",
    "check_size",
    "MAX_PARAMETERS",
    "contrastive_loss",
    "pair_losses",
    "PairLoss",
    "BatchShard",
    "LOSS_TERMS",
    "rollout_to",
]

#: Names of the loss terms, in the order of the paper (recon, dynamics, recon_pred, contrast) plus the total, and
#: "denoise" (the dynamics loss from perturbed latents, train --dyn-noise; 0 when that is off).
LOSS_TERMS = ("total", "recon", "dynamics", "recon_pred", "contrast", "denoise")


@dataclass(frozen=True)
class ModelSpec:
    """Everything that fixes the architecture (a checkpoint is only resumed when this is unchanged)."""

    observations: str  # "image" or "state"
    latent_dim: int  # d
    history: int  # h, stack length (1 for states)
    size: int  # S, mask side in px (0 for states)
    state_dim: int  # n, state dimension (0 for images)
    width: int  # channels of the first conv layer (doubled per layer, at most 8x), or MLP hidden units for states
    hidden: int  # hidden units of the encoder/decoder linear layer (images) and of the latent dynamics MLP
    dyn_layers: int  # hidden layers of the latent dynamics MLP
    encoder: str  # name of the encoder/decoder pair in ENCODERS ("conv3d" for images, "mlp" for states)


def _n_down(size: int) -> int:
    """Number of stride-2 spatial convolutions: halve while the map is wider than 4 px and even."""
    n = 0
    while size > 4 and size % 2 == 0:
        size //= 2
        n += 1
    return n


def _conv2d_of(layer: nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """``layer`` (kernel (kt, 4, 4), no time padding or stride) on ``x`` whose time axis is kt: the time axis
    folded into the channels, so one 2D convolution of the same weights (a view) computes it. The result equals the
    3D convolution's to float rounding, and the CPU's 2D kernels are faster (benchmarks/bench_train.py)."""
    w = layer.weight
    return F.conv2d(x.flatten(1, 2), w.flatten(1, 2), layer.bias, layer.stride[1:], layer.padding[1:])


def _conv_transpose2d_of(layer: nn.ConvTranspose3d, x: torch.Tensor) -> torch.Tensor:
    """``layer`` (kernel (kt, 4, 4), no time padding or stride) on ``x`` whose time axis is 1, as one transposed 2D
    convolution whose output channels are (out channel, frame): the output has kt frames, as the 3D layer's."""
    w = layer.weight  # (in, out, kt, kh, kw)
    c_out, kt = w.shape[1], w.shape[2]
    bias = None if layer.bias is None else layer.bias.repeat_interleave(kt)
    y = F.conv_transpose2d(x.flatten(1, 2), w.flatten(1, 2), bias, layer.stride[1:], layer.padding[1:])
    return y.view(y.shape[0], c_out, kt, *y.shape[2:])


class ConvEncoder(nn.Module):
    """First layer: a 3D conv whose kernel spans the whole stack in time, (h, 4, 4), so it reads motion directly
    and leaves a time axis of 1; then 3D convs with kernel (1, 4, 4). Each halves the spatial size. (Keeping the
    time axis through every layer cost 3x the time on a CPU at 32 px, h = 3, for no gain in what the latent sees.)
    As no layer moves along time, each runs as a 2D convolution of its own weights (:func:`_conv2d_of`): the same
    parameters and checkpoints, faster on a CPU."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        size, history, latent_dim, width, hidden = spec.size, spec.history, spec.latent_dim, spec.width, spec.hidden
        layers: list[nn.Module] = []
        ch_in, ch = 1, width
        s = size
        for i in range(_n_down(size)):
            kt = history if i == 0 else 1
            layers += [nn.Conv3d(ch_in, ch, kernel_size=(kt, 4, 4), stride=(1, 2, 2), padding=(0, 1, 1)), nn.ReLU()]
            ch_in, ch, s = ch, min(ch * 2, width * 8), s // 2
        self.conv = nn.Sequential(*layers)
        flat = ch_in * s * s
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, hidden), nn.ReLU(), nn.Linear(hidden, latent_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.conv:
            x = _conv2d_of(layer, x).unsqueeze(2) if isinstance(layer, nn.Conv3d) else layer(x)
        return torch.tanh(self.head(x))


class ConvDecoder(nn.Module):
    """Mirror of :class:`ConvEncoder` (the last transposed conv, kernel (h, 4, 4), restores the h frames);
    ``forward`` returns logits (apply a sigmoid for the image)."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        size, history, latent_dim, width, hidden = spec.size, spec.history, spec.latent_dim, spec.width, spec.hidden
        n = _n_down(size)
        chans = [width]
        for _ in range(n - 1):
            chans.append(min(chans[-1] * 2, width * 8))
        s = size >> n
        self.in_shape = (chans[-1], 1, s, s)
        flat = chans[-1] * s * s
        self.head = nn.Sequential(nn.Linear(latent_dim, hidden), nn.ReLU(), nn.Linear(hidden, flat), nn.ReLU())
        layers: list[nn.Module] = []
        rev = chans[::-1] + [1]
        for i in range(n):
            kt = history if i == n - 1 else 1
            layers.append(
                nn.ConvTranspose3d(rev[i], rev[i + 1], kernel_size=(kt, 4, 4), stride=(1, 2, 2), padding=(0, 1, 1))
            )
            if i < n - 1:
                layers.append(nn.ReLU())
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.head(z).view(z.shape[0], *self.in_shape)
        for layer in self.deconv:  # each a transposed 2D convolution of its weights (as in ConvEncoder)
            x = _conv_transpose2d_of(layer, x) if isinstance(layer, nn.ConvTranspose3d) else layer(x)
        return x


def _mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


class MLPEncoder(nn.Module):
    """MORALS: an MLP (two hidden layers of ``spec.width`` units) from the state to the latent, tanh output."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.net = _mlp(spec.state_dim, spec.latent_dim, spec.width, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))


class MLPDecoder(nn.Module):
    """The mirror of :class:`MLPEncoder`, linear output."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.net = _mlp(spec.latent_dim, spec.state_dim, spec.width, 2)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class LatentDynamics(nn.Module):
    """LD: (B, d) -> (B, d), an MLP with a tanh output."""

    def __init__(self, latent_dim: int, hidden: int = 128, layers: int = 2):
        super().__init__()
        self.net = _mlp(latent_dim, latent_dim, hidden, layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(z))


class LatentModel(nn.Module):
    """Encoder, decoder and latent dynamics together."""

    def __init__(self, spec: ModelSpec, encoder: nn.Module, decoder: nn.Module, dynamics: nn.Module):
        super().__init__()
        self.spec = spec
        self.encoder = encoder
        self.decoder = decoder
        self.dynamics = dynamics

    @property
    def is_image(self) -> bool:
        return self.spec.observations == "image"

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """The reconstruction: a sigmoid image stack, or the (normalised) state."""
        out = self.decoder(z)
        return torch.sigmoid(out) if self.is_image else out

    def recon_error(self, z: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """BCE (mean over pixels) for images, MSE (mean over components) for states."""
        return self.recon_from(self.decoder(z), target)

    def recon_from(self, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The same from the decoder's raw output (logits for images)."""
        if self.is_image:
            return F.binary_cross_entropy_with_logits(out, target)
        return F.mse_loss(out, target)


#: Encoder name -> (encoder class, decoder class), each constructed as ``cls(spec)``.
ENCODERS: dict[str, tuple[type[nn.Module], type[nn.Module]]] = {
    "conv3d": (ConvEncoder, ConvDecoder),
    "mlp": (MLPEncoder, MLPDecoder),
}
#: The encoder of each kind of observation when none is named (and of checkpoints older than the name).
DEFAULT_ENCODERS = {"image": "conv3d", "state": "mlp"}


def encoder_or_default(encoder: str | None, observations: str) -> str:
    """``encoder``, or the default of the observations when it is empty or None (a config left at "", a spec or
    config of a checkpoint from before the encoder was named)."""
    return encoder or DEFAULT_ENCODERS.get(observations, "")


def register_encoder(name: str, encoder: type[nn.Module], decoder: type[nn.Module]) -> None:
    """Make ``ModelSpec(encoder=name)`` build ``encoder(spec)`` and ``decoder(spec)`` (replaces an entry)."""
    if not isinstance(name, str) or not name:
        raise ValueError("an encoder needs a non-empty name")
    if not (callable(encoder) and callable(decoder)):
        raise TypeError(f"encoder {name!r}: the encoder and the decoder must be classes (called as cls(spec))")
    ENCODERS[name] = (encoder, decoder)


def encoder_classes(name: str) -> tuple[type[nn.Module], type[nn.Module]]:
    """The (encoder, decoder) classes registered as ``name``; an unknown name is a one-line UsageError."""
    if name in ENCODERS:
        return ENCODERS[name]
    from . import registry

    plugins = registry.entries(registry.ENCODER_GROUP)
    if name not in plugins:
        known = ", ".join(sorted(set(ENCODERS) | set(plugins)))
        raise UsageError(
            f"unknown encoder {name!r} (known: {known}): pick one of those, or register a pair in the "
            f"entry point group {registry.ENCODER_GROUP} (or with vmorals_cli.model.register_encoder)"
        )
    pair = registry.load_spec(plugins[name].value, "encoder")
    if not (isinstance(pair, tuple) and len(pair) == 2 and all(callable(c) for c in pair)):
        raise PluginError(f"encoder {name!r} ({plugins[name].value}) must be a tuple (encoder class, decoder class)")
    return pair


def spec_from_dict(d: dict) -> ModelSpec:
    """The ModelSpec stored in a checkpoint; one from before the encoder was named gets its observations' default."""
    return ModelSpec(**{**d, "encoder": encoder_or_default(d.get("encoder"), d.get("observations", ""))})


#: The most parameters a model may have (weights, gradients and Adam's two moments: 16 bytes each, 1.6 GB).
MAX_PARAMETERS = 100_000_000


def parameter_count(spec: ModelSpec) -> int:
    """The parameters of the networks ``spec`` builds, counted on torch's meta device (nothing is allocated)."""
    enc_cls, dec_cls = encoder_classes(spec.encoder)
    with torch.device("meta"):
        nets = (enc_cls(spec), dec_cls(spec), LatentDynamics(spec.latent_dim, spec.hidden, spec.dyn_layers))
    return sum(p.numel() for net in nets for p in net.parameters())


def check_size(spec: ModelSpec) -> None:
    """A one-line ResourceError, before anything is allocated, when the model would exceed :data:`MAX_PARAMETERS`."""
    try:
        n = parameter_count(spec)
    except UsageError:
        raise
    except Exception:  # a plugin encoder that cannot be built on the meta device: no estimate
        return
    if n > MAX_PARAMETERS:
        where = f" at {spec.size} px" if spec.observations == "image" else ""
        raise ResourceError(
            f"a model of {n:,} parameters (--width {spec.width}, --hidden {spec.hidden}{where}) needs about "
            f"{16 * n / 1e9:,.1f} GB to train, more than the {MAX_PARAMETERS:,} parameters allowed: lower --width "
            "or --hidden"
        )


def build_model(spec: ModelSpec) -> LatentModel:
    if spec.latent_dim < 1:
        raise ValueError("latent dimension must be >= 1")
    if spec.observations not in DEFAULT_ENCODERS:
        raise ValueError(f"unknown observations {spec.observations!r}")
    check_size(spec)
    enc_cls, dec_cls = encoder_classes(spec.encoder)
    enc, dec = enc_cls(spec), dec_cls(spec)
    dyn = LatentDynamics(spec.latent_dim, spec.hidden, spec.dyn_layers)
    return LatentModel(spec, enc, dec, dyn)


def contrastive_loss(z: torch.Tensor, labels: torch.Tensor, margin: float, intra: float = 1.0,
                     pull: torch.Tensor | None = None) -> torch.Tensor:
    """Paper eq. 4 with means: mean over (success, failure) pairs of max(0, m - |z_p - z_n|^2), plus ``intra`` times
    the mean squared distance over distinct pairs within the success class and within the failure class (1 = the
    paper; 0 = the inter-class term alone, as in MORALS). ``pull`` (one weight in [0, 1] per row of ``z``) weighs
    each within-class pair (i, j) by pull_i * pull_j. A term whose class (or pair of classes) is absent from ``z``
    contributes 0."""
    d2 = torch.cdist(z, z).pow(2)
    pos = labels.bool()
    neg = ~pos
    zero = z.new_zeros(())
    inter = F.relu(margin - d2[pos][:, neg]).mean() if pos.any() and neg.any() else zero
    total = inter
    for cls in (pos, neg) if intra > 0 else ():
        n = int(cls.sum())
        if n >= 2:
            block = d2[cls][:, cls]
            if pull is not None:
                block = block * (pull[cls][:, None] * pull[cls][None, :])
            total = total + intra * block.sum() / (n * (n - 1))  # the diagonal is 0: mean over i != j
    return total


def pair_losses(
    model: LatentModel,
    x: torch.Tensor,
    x_next: torch.Tensor,
    labels: torch.Tensor,
    weights: tuple[float, float, float, float],
    margin: float,
    x_more: list[torch.Tensor] | None = None,
    noise: float = 0.0,
    shard: BatchShard | None = None,
    recon_rollout: bool = False,
    intra: float = 1.0,
    pull: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The four losses of one batch of pairs (x_k, x_{k+τ}, y) and their weighted total.

    ``x_more`` (the stacks at k+2τ, ..., k+mτ) extends the dynamics term to a rollout: the mean over j = 1..m of
    MSE(LD^j(z_k), E(x_{k+jτ})), which trains LD against its own compounding error (the graph stage iterates it).

    ``noise`` = σ > 0 adds the term "denoise": MSE(LD(z_k + σ·ε), z_{k+τ}) with ε ~ N(0, I) and z_k, z_{k+τ}
    held fixed (no gradient into the encoder), weighted like the dynamics term. It trains LD to map a
    neighbourhood of the data back onto the data's next latents, so the data are attracting for LD: the cells
    around the training latents (which the graph stage evaluates, off the data) map inward instead of drifting
    out of the model. docs/training.md says why and what it did.

    ``shard`` (train under torchrun): the batch is this process's rows of a global batch; the contrastive term is
    the global batch's (over the latents of every process's rows, :meth:`BatchShard.gather`) and the noise is this
    process's rows of the global batch's, so that the processes together compute the global batch's losses and
    gradient (the per-row terms are this process's means; their mean over processes is the global one).

    ``recon_rollout``: the reconstruction-of-prediction term over the rollout too, the mean over j = 1..m of
    BCE(D(LD^j(z_k)), x_{k+jτ}) (1 + len(x_more) decoded predictions instead of one). Unlike the latent rollout, it
    cannot be lowered by shrinking the latent, and predicting the frames several steps ahead needs the velocities.
    ``intra`` scales the contrastive term's within-class pull and ``pull`` (the weights of the rows of x, then of
    x_next) weighs it per latent (:func:`contrastive_loss`).
    """
    b = x.shape[0]
    x_more = list(x_more or [])
    z_all = model.encode(torch.cat([x, x_next, *x_more]))  # one encoder pass for every stack
    z, z_next = z_all[:b], z_all[b : 2 * b]
    z_pred = model.dynamics(z)
    dyn = F.mse_loss(z_pred, z_next)
    z_roll, rolled = z_pred, [z_pred]
    for j in range(len(x_more)):
        z_roll = model.dynamics(z_roll)
        rolled.append(z_roll)
        dyn = dyn + F.mse_loss(z_roll, z_all[(j + 2) * b : (j + 3) * b])
    dyn = dyn / (1 + len(x_more))
    decoded = rolled if recon_rollout else rolled[:1]
    logits = model.decoder(torch.cat([z, *decoded]))  # one pass for the reconstruction and the predictions
    targets = [x_next, *x_more][: len(decoded)]
    terms = {
        "recon": model.recon_from(logits[:b], x),
        "dynamics": dyn,
        "recon_pred": sum(model.recon_from(logits[(j + 1) * b : (j + 2) * b], t) for j, t in enumerate(targets))
        / len(targets),
    }
    if shard is not None:  # the latents and labels of every process's rows, in the global batch's order
        both, labels = shard.gather(torch.cat([z, z_next], dim=1)), shard.gather(labels)
        zc, zc_next = both[:, : z.shape[1]], both[:, z.shape[1] :]
        if pull is not None:
            pull = shard.gather(pull.view(2, -1).T).T.reshape(-1)
    else:
        zc, zc_next = z, z_next
    terms["contrast"] = contrastive_loss(torch.cat([zc, zc_next]), torch.cat([labels, labels]), margin, intra, pull)
    if noise > 0:
        eps = torch.randn_like(z) if shard is None else shard.randn_like(z)
        z_in = z.detach() + noise * eps
        terms["denoise"] = F.mse_loss(model.dynamics(z_in), z_next.detach())
    else:
        terms["denoise"] = z.new_zeros(())
    l1, l2, l3, l4 = weights
    terms["total"] = (l1 * terms["recon"] + l2 * (terms["dynamics"] + terms["denoise"]) + l3 * terms["recon_pred"]
                      + l4 * terms["contrast"])
    return terms


def rollout_to(dynamics: nn.Module, z: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
    """LD^{steps[i]}(z[i]) for every row i (``steps`` a long tensor, >= 0). The rows are iterated together, sorted
    by their count, and each step evaluates only the rows that still need it (half the work of iterating every row
    to the largest count when the counts are spread evenly)."""
    if steps.numel() == 0:
        return z
    order = torch.argsort(steps, descending=True, stable=True)
    counts = steps[order].tolist()
    n_at_least = [0] * (counts[0] + 2)  # n_at_least[s]: rows that need s steps or more (a prefix of the order)
    for c in counts:
        n_at_least[c] += 1
    for s in range(counts[0] - 1, -1, -1):
        n_at_least[s] += n_at_least[s + 1]
    sorted_z = cur = z[order]
    pieces = []  # the rows done after s steps, s = 1, 2, ...: reversed and then the 0-step rows, the sorted order
    for s in range(1, counts[0] + 1):
        cur = dynamics(cur[: n_at_least[s]])
        pieces.append(cur[n_at_least[s + 1] :])
    done = torch.cat([*reversed(pieces), sorted_z[n_at_least[1] :]])
    return done[torch.argsort(order)]


class PairLoss(nn.Module):
    """:func:`pair_losses` of ``model`` as a module's forward: DistributedDataParallel averages the gradients of
    what its wrapped module's forward ran, so train under torchrun wraps this (the networks are ``self.model``)."""

    def __init__(self, model: LatentModel):
        super().__init__()
        self.model = model

    def forward(self, *args, **kwargs) -> dict[str, torch.Tensor]:  # type: ignore[override]
        return pair_losses(self.model, *args, **kwargs)


class _ScaleGrad(torch.autograd.Function):
    """The identity; the gradient multiplied by ``scale``."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, scale: float) -> torch.Tensor:  # type: ignore[override]
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        return grad * ctx.scale, None


class BatchShard:
    """Process ``rank`` of ``world`` holds rows ``[rank*n, (rank+1)*n)`` of each global batch of ``world*n`` rows
    (train under torchrun; ``distributed.Dist.shard``).

    The per-row loss terms are means, so the mean over processes of each process's means is the global batch's,
    and DistributedDataParallel's mean of the gradients is the global batch's gradient. The contrastive loss is over
    *pairs* of rows: each process computes it on the gathered latents of all rows, with the gradient of its own rows
    multiplied by ``world`` (:meth:`gather`), so that the mean over processes is again the global batch's gradient.
    """

    def __init__(self, rank: int, world: int):
        self.rank, self.world = rank, world

    def gather(self, t: torch.Tensor) -> torch.Tensor:
        """Every process's rows of ``t`` in rank order (= the global batch's order); this process's rows keep their
        gradient, multiplied by ``world``; the other rows are constants."""
        import torch.distributed as dist

        parts = [torch.empty_like(t) for _ in range(self.world)]
        dist.all_gather(parts, t.detach().contiguous())
        parts[self.rank] = _ScaleGrad.apply(t, float(self.world)) if t.requires_grad else t
        return torch.cat(parts)

    def randn_like(self, t: torch.Tensor) -> torch.Tensor:
        """This process's rows of standard normal noise drawn for the whole global batch: the numbers a single
        process draws with ``torch.randn_like`` on the whole batch, and the same RNG state afterwards."""
        n = t.shape[0]
        noise = torch.randn((self.world * n, *t.shape[1:]), dtype=t.dtype, device=t.device)
        return noise[self.rank * n : (self.rank + 1) * n]
