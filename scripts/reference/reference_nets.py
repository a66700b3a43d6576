"""The pieces both reference workers share (learners_reference.py, continuous_reference.py): a
dataset's columns and minibatches, and exid's MLP rebuilt from the weights exid saved."""

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class Data:
    """The dataset's columns as tensors, and minibatches by row index; actions as int64 indices
    (discrete) or float32 vectors (continuous)."""

    def __init__(self, path, action_type=np.int64):
        arrays = np.load(path)
        self.arrays = arrays
        self.observations = torch.from_numpy(arrays["observations"].astype(np.float32))
        self.actions = torch.from_numpy(arrays["actions"].astype(action_type))
        self.rewards = torch.from_numpy(arrays["rewards"].astype(np.float32))
        self.next_observations = torch.from_numpy(arrays["next_observations"].astype(np.float32))
        self.terminated = torch.from_numpy(arrays["terminated"].astype(np.float32))
        self.len = self.observations.shape[0]

    def rows(self, index):
        return Batch(
            self.observations.index_select(0, index),
            self.actions.index_select(0, index),
            self.rewards.index_select(0, index),
            self.next_observations.index_select(0, index),
            self.terminated.index_select(0, index),
            index,
        )

    def sample(self, generator, size):
        return self.rows(torch.randint(self.len, (size,), generator=generator))


@dataclasses.dataclass
class Batch:
    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    terminated: torch.Tensor
    index: torch.Tensor


class Mlp(nn.Module):
    """Linear–SELU (or ReLU) blocks and a linear output, as exid's `nets::Mlp`."""

    def __init__(self, inputs, hidden, outputs, activation=F.selu):
        super().__init__()
        widths = [inputs] + list(hidden)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths, widths[1:]))
        self.output = nn.Linear(widths[-1], outputs)
        self.activation = activation

    def features(self, x):
        for layer in self.hidden:
            x = self.activation(layer(x))
        return x

    def forward(self, x):
        return self.output(self.features(x))


def mlp_from(state, prefix, activation=F.selu):
    """The network exid saved under `prefix.` (its shapes give the sizes)."""
    count = 0
    while f"{prefix}.hidden{count}.weight" in state:
        count += 1
    if count == 0 and f"{prefix}.output.weight" not in state:
        raise KeyError(f"the saved state has no network '{prefix}'")
    hidden = [state[f"{prefix}.hidden{i}.weight"].shape[0] for i in range(count)]
    output = state[f"{prefix}.output.weight"]
    net = Mlp(output.shape[1] if count == 0 else state[f"{prefix}.hidden0.weight"].shape[1], hidden, output.shape[0], activation)
    with torch.no_grad():
        for i, layer in enumerate(net.hidden):
            layer.weight.copy_(torch.from_numpy(state[f"{prefix}.hidden{i}.weight"]))
            layer.bias.copy_(torch.from_numpy(state[f"{prefix}.hidden{i}.bias"]))
        net.output.weight.copy_(torch.from_numpy(output))
        net.output.bias.copy_(torch.from_numpy(state[f"{prefix}.output.bias"]))
    return net
