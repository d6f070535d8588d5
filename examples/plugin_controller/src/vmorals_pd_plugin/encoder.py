"""An example encoder plugin: a plain MLP over the flattened mask stack (no convolutions), and its mirror.

Registered in pyproject.toml as ``flat`` in the entry point group ``vmorals.encoders``; train with
``vmorals train --encoder flat``. Each class is built as ``cls(spec)`` (vmorals_cli.model.ModelSpec).
"""

from __future__ import annotations

import torch
from torch import nn


class FlatEncoder(nn.Module):
    """(B, 1, h, S, S) masks -> (B, d) in [-1, 1]."""

    def __init__(self, spec):
        super().__init__()
        n = spec.history * spec.size * spec.size
        self.net = nn.Sequential(nn.Flatten(), nn.Linear(n, spec.hidden), nn.ReLU(), nn.Linear(spec.hidden, spec.latent_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))


class FlatDecoder(nn.Module):
    """(B, d) -> logits of the (B, 1, h, S, S) stack."""

    def __init__(self, spec):
        super().__init__()
        self.shape = (1, spec.history, spec.size, spec.size)
        n = spec.history * spec.size * spec.size
        self.net = nn.Sequential(nn.Linear(spec.latent_dim, spec.hidden), nn.ReLU(), nn.Linear(spec.hidden, n))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).view(z.shape[0], *self.shape)


#: What the entry point names: (encoder class, decoder class).
FLAT = (FlatEncoder, FlatDecoder)
