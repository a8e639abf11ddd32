"""SAC continued from a committed expert without the collapse of an empty replay buffer.

Continuing a SAC expert with a fresh buffer filled by uniform random actions pulls its critics
towards states the expert never visits, and the actor follows them down (the Ant expert fell from
2854 to 107 and 200 that way). `WarmStartSAC` is SAC with two changes, both set by an expert recipe
(`pbvi_bench.expert_training.ExpertConfig`):

- `warmup_actions = "expert"`: the `learning_starts` steps are acted by the policy the run starts
  from, so the buffer first holds the expert's own behaviour;
- `critic_warmup_steps`: for that many steps after `learning_starts` only the critics learn; the
  actor and the entropy coefficient stay as loaded until the critics fit the expert's returns.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC

from pbvi_bench.errors import PbviError

WARMUP_ACTIONS = ("random", "expert")
"""Who acts during SAC's `learning_starts` steps: uniform random actions (SB3's own), or the policy
the run starts from."""


class WarmStartSAC(SAC):
    """SAC whose warm-up is acted by its own policy (when `expert_warmup`) and whose actor and
    entropy coefficient stay fixed until `learning_starts + critic_warmup_steps` steps.

    Its saved model is an ordinary SAC model: the two settings are not saved, `configure` sets them.
    """

    expert_warmup: bool = False
    critic_warmup_steps: int = 0

    def configure(self, *, warmup_actions: str, critic_warmup_steps: int) -> WarmStartSAC:
        """Set the warm-up (see the module docstring; `check_warmup` refuses a bad one); returns the model."""
        self.expert_warmup = warmup_actions == "expert"
        self.critic_warmup_steps = int(critic_warmup_steps)
        return self

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "expert_warmup", "critic_warmup_steps"]

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        return super()._sample_action(0 if self.expert_warmup else learning_starts, action_noise, n_envs)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        # SB3 trains after each step once num_timesteps > learning_starts.
        if self.num_timesteps > self.learning_starts + self.critic_warmup_steps:
            super().train(gradient_steps, batch_size)
            return
        # Critics only: the actor's parameters take no gradient (Adam skips them), and without its
        # optimizer SAC uses `ent_coef_tensor`, here the loaded coefficient, as a constant.
        entropy_optimizer, had_tensor = self.ent_coef_optimizer, hasattr(self, "ent_coef_tensor")
        if entropy_optimizer is not None:
            self.ent_coef_tensor = torch.exp(self.log_ent_coef.detach())
            self.ent_coef_optimizer = None
        actor = list(self.actor.parameters())
        for parameter in actor:
            parameter.requires_grad_(False)
        try:
            super().train(gradient_steps, batch_size)
        finally:
            for parameter in actor:
                parameter.requires_grad_(True)
            if entropy_optimizer is not None:
                self.ent_coef_optimizer = entropy_optimizer
                if not had_tensor:
                    del self.ent_coef_tensor


def check_warmup(warmup_actions: str, critic_warmup_steps: int, *, algorithm: str, init_from: str) -> None:
    """Refuse a warm-up a recipe cannot have.

    Raises:
        PbviError: an unknown `warmup_actions`, a negative `critic_warmup_steps`, either set for an
            algorithm other than SAC, or expert actions without an `init_from` expert to act.
    """
    if warmup_actions not in WARMUP_ACTIONS:
        raise PbviError(f"warmup_actions={warmup_actions!r}; allowed: {list(WARMUP_ACTIONS)}")
    if int(critic_warmup_steps) < 0:
        raise PbviError(f"critic_warmup_steps={critic_warmup_steps} must be >= 0")
    if (warmup_actions != "random" or critic_warmup_steps) and algorithm != "SAC":
        raise PbviError(
            f"warmup_actions and critic_warmup_steps are SAC settings; this recipe trains {algorithm}"
        )
    if warmup_actions == "expert" and not init_from:
        raise PbviError("warmup_actions='expert' needs init_from: the expert whose actions fill the buffer")
