"""Speed of a `bvi` training step: its M weight samples are one batched computation.

Swimmer-sized problem: obs_dim 8, act_dim 2, the paper's 90-30-10 network, M = 10, batch 500.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pbvi_bench import policies
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.policies.networks import truncated_normal_

OBS_DIM, ACT_DIM, BATCH, SAMPLES = 8, 2, 500, 10


def swimmer_sized(num_steps: int, seed: int) -> Demonstrations:
    return Demonstrations.synthetic(
        num_episodes=10, steps=num_steps // 10, obs_dim=OBS_DIM, act_dim=ACT_DIM, seed=seed
    )


def bvi_step():
    """A paper-config `bvi` step (M = 10) on a minibatch of 500."""
    policy = policies.make("bvi", num_samples=SAMPLES)
    data = swimmer_sized(5000, seed=0)
    x, y = policy._initialize(data.observations, data.actions)
    x, y = x[:BATCH].contiguous(), y[:BATCH].contiguous()
    return lambda: policy._train_step(x, y, 1)


class SamplingBayesianLinear(nn.Module):
    """A mean-field Bayesian linear layer that draws its weights inside `forward`.

    This is how blitz (`BayesianLinear`) and bayesian-torch (`LinearReparameterization`) layers
    work: each forward pass samples one weight matrix and records log q(w) and log p(w), so M
    samples cost M sequential forward and backward passes.
    """

    def __init__(self, fan_in: int, fan_out: int, generator: torch.Generator) -> None:
        super().__init__()
        self.weight_mu = nn.Parameter(torch.empty(fan_out, fan_in))
        self.weight_rho = nn.Parameter(torch.empty(fan_out, fan_in))
        self.bias_mu = nn.Parameter(torch.zeros(fan_out))
        self.bias_rho = nn.Parameter(torch.empty(fan_out))
        with torch.no_grad():
            truncated_normal_(self.weight_mu, 0.0, 1 / math.sqrt(fan_in), generator)
            truncated_normal_(self.weight_rho, -3.0, 1 / math.sqrt(fan_in), generator)
            truncated_normal_(self.bias_rho, -3.0, 1.0, generator)
        self.log_ratio = torch.zeros(())

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        log_ratio = torch.zeros(())
        sampled = []
        for mu, rho in ((self.weight_mu, self.weight_rho), (self.bias_mu, self.bias_rho)):
            sigma = F.softplus(rho)
            noise = torch.randn_like(sigma)
            value = mu + sigma * noise
            log_q = (-sigma.log() - 0.5 * noise.square()).sum()
            log_p = (-0.5 * value.square()).sum()
            log_ratio = log_ratio + log_q - log_p
            sampled.append(value)
        self.log_ratio = log_ratio
        return F.linear(inputs, sampled[0], sampled[1])


def sequential_reference_step():
    """M forward/backward passes through per-forward-sampling layers, then one Adam step."""
    generator = torch.Generator().manual_seed(0)
    sizes = (OBS_DIM, 90, 30, 10, ACT_DIM)
    layers = [SamplingBayesianLinear(i, o, generator) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    network = nn.ModuleList(layers)
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3)
    x = torch.randn(BATCH, OBS_DIM, generator=generator)
    y = torch.randn(BATCH, ACT_DIM, generator=generator)
    theta, variance, scale = 0.5, 100.0, 1e12

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        for _ in range(SAMPLES):
            hidden = x
            for index, layer in enumerate(layers):
                hidden = layer(hidden)
                if index < len(layers) - 1:
                    hidden = torch.relu(hidden)
            complexity = sum(layer.log_ratio for layer in layers)
            nll = 0.5 * (y - hidden).square().sum() / variance
            ((theta / scale * complexity + nll) / SAMPLES).backward()
        optimizer.step()

    return step


def test_bvi_step_costs_about_a_dnn_step_on_m_times_the_batch(speed_ratio):
    """≤ 1.5× a `dnn` step on M × 500 = 5000 steps: the same matrix work."""
    dnn = policies.make("dnn")
    data = swimmer_sized(SAMPLES * BATCH, seed=1)
    x, y = dnn._initialize(data.observations, data.actions)
    ratio = speed_ratio(bvi_step(), lambda: dnn._train_step(x, y, 1), rounds=30)
    print(f"bvi step / dnn step on {SAMPLES * BATCH}: {ratio:.2f}")
    assert ratio <= 1.5


def test_bvi_step_beats_m_sequential_sampling_passes(speed_ratio):
    """≥ 3× faster than M sequential forward/backward passes of a per-forward-sampling layer."""
    ratio = speed_ratio(bvi_step(), sequential_reference_step(), rounds=15)
    print(f"bvi step / {SAMPLES} sequential passes: {ratio:.2f} ({1 / ratio:.1f}x faster)")
    assert ratio <= 1 / 3
