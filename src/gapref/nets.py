"""Small networks shared by the learner, the reward model and the discriminator.

An ensemble of n MLPs is stored as stacked weights and evaluated with one batched matmul
per layer (``torch.baddbmm``): SAC's twin critics, the reward ensemble and the discriminator
are all tiny, so the cost of a forward pass is the number of calls, not the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class EnsembleMLP(nn.Module):
    """``n`` independent ReLU MLPs with the same shape, evaluated in one pass.

    Input ``[B, in_dim]`` (the same batch for every member) or ``[n, B, in_dim]``;
    output ``[n, B, out_dim]``.
    """

    def __init__(self, n: int, in_dim: int, hidden: Sequence[int], out_dim: int) -> None:
        super().__init__()
        self.n = n
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            # nn.Linear's default initialisation, drawn independently for every member.
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(
                nn.Parameter(torch.empty(n, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(nn.Parameter(torch.empty(n, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ensemble_forward(list(self.weights), list(self.biases), x)

    def detached_forward(self, x: torch.Tensor) -> torch.Tensor:
        """Forward with the parameters cut from the graph: gradients reach ``x`` only.

        SAC's actor loss needs dQ/da through the critics without training the critics.
        """
        return ensemble_forward(
            [w.detach() for w in self.weights], [b.detach() for b in self.biases], x
        )


def ensemble_forward(
    weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], x: torch.Tensor
) -> torch.Tensor:
    """Evaluate stacked MLP layers: ``x`` ``[B, in]`` or ``[n, B, in]`` -> ``[n, B, out]``."""
    n = weights[0].shape[0]
    if x.dim() == 2:
        x = x.unsqueeze(0).expand(n, -1, -1)
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        x = torch.baddbmm(b, x, w)
        if i < last:
            x = torch.relu(x)
    return x


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """A plain ReLU MLP."""
    layers: list[nn.Module] = []
    sizes = [in_dim, *hidden]
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
    layers.append(nn.Linear(sizes[-1], out_dim))
    return nn.Sequential(*layers)
