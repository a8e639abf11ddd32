"""SAC continued from an expert: the expert acts the warm-up, then the critics learn alone."""

from __future__ import annotations

import dataclasses
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from pbvi_bench import expert_training
from pbvi_bench.errors import PbviError
from pbvi_bench.expert_training import ExpertConfig, train_expert
from pbvi_bench.experts import EXPERTS_DIR, Expert, infer_algorithm
from pbvi_bench.warm_start import WarmStartSAC


def _model(warmup_actions: str = "random", critic_warmup_steps: int = 0) -> WarmStartSAC:
    model = WarmStartSAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        learning_starts=50,
        batch_size=16,
        buffer_size=1000,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [8]},
    )
    with torch.no_grad():  # a near-deterministic actor (std e^-20), so the buffer shows who acted
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(-20.0)
    return model.configure(warmup_actions=warmup_actions, critic_warmup_steps=critic_warmup_steps)


def _parameters(module: torch.nn.Module) -> list[np.ndarray]:
    return [p.detach().clone().numpy() for p in module.parameters()]


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("warmup_actions", ["random", "expert"])
def test_the_warmup_is_acted_by_the_policy_only_when_asked(warmup_actions):
    model = _model(warmup_actions)
    model.learn(40)  # inside learning_starts: no update yet
    buffer = model.replay_buffer
    observations, actions = buffer.observations[:40, 0], buffer.actions[:40, 0]
    policy_actions = model.policy.scale_action(model.predict(observations, deterministic=True)[0])
    gap = np.abs(actions - policy_actions).max()
    if warmup_actions == "expert":
        assert gap < 1e-3
    else:
        assert gap > 0.1  # uniform random actions


def test_the_critics_learn_alone_for_critic_warmup_steps_then_the_actor_too():
    model = _model("expert", critic_warmup_steps=60)
    actor, critic, entropy = (
        _parameters(model.actor),
        _parameters(model.critic),
        float(model.log_ent_coef.detach()),
    )
    model.learn(110)  # 50 warm-up steps, then 60 of critics only
    assert _same(_parameters(model.actor), actor)
    assert float(model.log_ent_coef.detach()) == entropy
    assert not _same(_parameters(model.critic), critic)
    assert model.ent_coef_optimizer is not None and not hasattr(model, "ent_coef_tensor")
    model.learn(20, reset_num_timesteps=False)
    assert not _same(_parameters(model.actor), actor)
    assert float(model.log_ent_coef.detach()) != entropy


def test_without_a_critic_warmup_the_actor_learns_from_learning_starts():
    model = _model("expert")
    actor = _parameters(model.actor)
    model.learn(60)
    assert not _same(_parameters(model.actor), actor)


def test_its_saved_model_is_a_plain_sac_model(tmp_path):
    model = _model("expert", critic_warmup_steps=60)
    model.learn(70)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert "critic_warmup_steps" not in data and "expert_warmup" not in data
    assert infer_algorithm(tmp_path / "model.zip") == "SAC"
    loaded = SAC.load(tmp_path / "model.zip", device="cpu")
    assert _same(_parameters(loaded.actor), _parameters(model.actor))


ANT_CONTINUED = ExpertConfig(
    algorithm="SAC",
    total_timesteps=300,
    eval_every=300,
    eval_episodes=1,
    normalize_observations=False,
    init_from="pbvi/Ant-v0",
    warmup_actions="expert",
    critic_warmup_steps=100,
    hyperparameters={"learning_starts": 200, "buffer_size": 1000, "batch_size": 16},
    policy={"net_arch": [256, 256]},
)


def test_a_continued_expert_keeps_its_actor_through_the_warmup(tmp_path, monkeypatch):
    monkeypatch.setattr(expert_training, "FINAL_EPISODES", 1)
    record = train_expert("pbvi/Ant-v0", ANT_CONTINUED, tmp_path, progress=False)
    assert record["config"]["warmup_actions"] == "expert" and record["config"]["critic_warmup_steps"] == 100
    start, continued = Expert.load(EXPERTS_DIR / "Ant-v0"), Expert.load(tmp_path)
    assert _same(_parameters(continued.model.actor), _parameters(start.model.actor))
    assert not _same(_parameters(continued.model.critic), _parameters(start.model.critic))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"warmup_actions": "policy"}, r"warmup_actions='policy'; allowed: \['random', 'expert'\]"),
        ({"critic_warmup_steps": -1}, "critic_warmup_steps=-1 must be >= 0"),
        ({"algorithm": "PPO", "hyperparameters": {}}, "are SAC settings; this recipe trains PPO"),
        ({"init_from": ""}, "warmup_actions='expert' needs init_from"),
    ],
)
def test_a_warmup_a_recipe_cannot_have_is_refused_before_any_step(tmp_path, change, message):
    with pytest.raises(PbviError, match=message):
        train_expert("pbvi/Ant-v0", dataclasses.replace(ANT_CONTINUED, **change), tmp_path, progress=False)
    assert not (tmp_path / "model.zip").exists()
