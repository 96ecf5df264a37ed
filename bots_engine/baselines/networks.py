"""Small building blocks shared by the deep-RL baselines."""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import torch
from torch import nn


def mlp(inputs: int, hidden: Sequence[int], outputs: int) -> nn.Sequential:
    """Fully connected network with ReLU between layers and a linear output."""
    layers: list[nn.Module] = []
    width = inputs
    for h in hidden:
        layers += [nn.Linear(width, int(h)), nn.ReLU()]
        width = int(h)
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


def observations(features: np.ndarray) -> torch.Tensor:
    """The network input: the xTS feature vector ``[1, obs]`` without its constant 1."""
    return torch.as_tensor(features[:, 1:], dtype=torch.float32)


def sample_categorical(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per row of ``probs (N, A)`` by inverse CDF on the study's random stream."""
    cum = np.cumsum(probs, axis=1)
    u = cast(np.ndarray, rng.random(probs.shape[0]))[:, None] * cum[:, -1:]  # numpy types random(<Any>) as a float
    return np.minimum((u > cum).sum(axis=1), probs.shape[1] - 1)


def seeded_init(module: nn.Module, seed: int) -> None:
    """Re-initialise ``module``'s layers from ``seed`` (PyTorch's default initialisers, own generator)."""
    devices_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            layer.reset_parameters()
    torch.random.set_rng_state(devices_state)
