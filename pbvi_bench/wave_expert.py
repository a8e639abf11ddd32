"""A swimmer6 demonstrator by a cheaper route than RL: a travelling-wave controller tuned by CMA-ES,
distilled into a stable-baselines3 PPO policy.

DMC swimmer6 defeats PPO and SAC on this machine's budget (`baselines/experts/dmc-swimmer6.toml`
says how), yet it is a swimmer: a wave travelling down the body propels it, and bending the body
towards the target steers it. `WaveController` is such a wave as a function of the observation
alone (a Markov policy a learner can imitate):

- the body's phase is read from its joint angles q (five) against a wave of phase lag `delta`
  per joint: phi = atan2(sum_j q_j sin(delta j), sum_j q_j cos(delta j));
- joint j is driven `lead` ahead of that phase, so the wave keeps travelling:
  u_j = a (1 + taper (j - 2) / 5) cos(phi + lead - delta j) + bias, clipped to [-1, 1];
- the amplitude falls near the target, a = amplitude tanh(approach |t|), so the swimmer stops
  there, and the bias steers: bias = steer_x t_x / |t| + steer_y t_y / |t|, with t the nose-to-target
  vector in the head's frame (`to_target`).

`search` tunes its seven numbers by CMA-ES (the `cma` package) on the episodes' mean return, all
candidates of a generation on the same reset seeds. `distill` then fits a PPO policy network to the
controller's actions by DAgger (the student drives, the controller labels the states it visits),
so the demonstrator is an SB3 expert like every other: `Expert.load`, its Gaussian with the
recipe's `action_std`, the datasets and the harness take it unchanged. `train_wave_expert` is the
recipe's run, which `pbvi-bench experts train` makes for `algorithm = "CMA-ES"`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from pbvi_bench.errors import PbviError
from pbvi_bench.rollout import random_policy_returns, rollout

ALGORITHM = "CMA-ES"
"""The `algorithm` of an expert recipe that `train_wave_expert` runs."""
SEARCH_SEED = 3_000_000
"""Reset seed of the first episode of the search's first generation; generation g starts at
SEARCH_SEED + g * episodes, so every generation meets new targets."""
OBSERVATION_SLICES = {"body_velocities": slice(0, 18), "joints": slice(18, 23), "to_target": slice(23, 25)}
"""Where swimmer6's observation arrays lie in its flat observation (`pbvi_bench.dmc_wrapper`)."""
DAGGER_SEED = 4_000_000
"""Reset seed of the first episode of DAgger's first round; round r starts at DAGGER_SEED + r * dagger_episodes."""
SETTINGS = {
    "popsize": 10,
    "episodes": 6,
    "sigma0": 0.5,
    "initial": [3.0, 1.2, 1.5, 0.0, 0.0, 3.0, 0.0],
    "action_std": 0.1,
    "dagger_rounds": 4,
    "dagger_episodes": 10,
    "fit_epochs": 30,
    "learning_rate": 1e-3,
}
"""The recipe's `hyperparameters` and their defaults: CMA-ES's population, episodes per candidate,
initial step size and mean (the controller's numbers, in `WaveController` order); the expert's action
noise; DAgger's rounds, episodes per round, epochs per fit and Adam's learning rate."""


@dataclass(frozen=True)
class WaveController:
    """A travelling-wave swimming controller of swimmer6's observation (see the module docstring)."""

    amplitude: float
    delta: float
    lead: float
    steer_x: float
    steer_y: float
    approach: float
    taper: float

    @classmethod
    def from_vector(cls, values: Any) -> WaveController:
        """The controller of numbers in field order (a CMA-ES candidate)."""
        values = [float(v) for v in values]
        if len(values) != len(fields(cls)):
            raise PbviError(f"a wave controller has {len(fields(cls))} numbers, got {len(values)}: {values}")
        return cls(*values)

    def vector(self) -> list[float]:
        """Its numbers in field order."""
        return [float(getattr(self, f.name)) for f in fields(self)]

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] for a batch of flat observations (batch, 25)."""
        obs = np.atleast_2d(np.asarray(observations, dtype=np.float64))
        if obs.shape[1] != OBSERVATION_SLICES["to_target"].stop:
            raise PbviError(f"a wave controller reads swimmer6's 25 observation numbers, got {obs.shape[1]}")
        q, target = obs[:, OBSERVATION_SLICES["joints"]], obs[:, OBSERVATION_SLICES["to_target"]]
        joint = np.arange(q.shape[1])
        phase = np.arctan2(q @ np.sin(self.delta * joint), q @ np.cos(self.delta * joint))
        distance = np.hypot(target[:, 0], target[:, 1])
        direction = target / (distance[:, None] + 1e-6)
        bias = self.steer_x * direction[:, 0] + self.steer_y * direction[:, 1]
        size = self.amplitude * np.tanh(self.approach * distance)
        taper = 1.0 + self.taper * (joint - 2) / q.shape[1]
        wave = np.cos(phase[:, None] + self.lead - self.delta * joint[None, :])
        return np.clip(size[:, None] * taper[None, :] * wave + bias[:, None], -1.0, 1.0)


def settings_of(hyperparameters: dict[str, Any]) -> dict[str, Any]:
    """The recipe's settings: `SETTINGS` updated by `hyperparameters`; an unknown key is an error."""
    unknown = sorted(set(hyperparameters) - set(SETTINGS))
    if unknown:
        raise PbviError(f"unknown {ALGORITHM} hyperparameters {unknown!r}; allowed: {sorted(SETTINGS)}")
    return {**SETTINGS, **hyperparameters}


def episode_returns(controller: WaveController, env_id: str, *, episodes: int, seed: int) -> np.ndarray:
    """The controller's undiscounted returns on `episodes` episodes resetting with seed + i (lock-step)."""
    return rollout(controller, env_id, episodes=episodes, seed=seed, strict=True).returns


def search(
    env_id: str,
    settings: dict[str, Any],
    *,
    generations: int,
    seed: int,
    initial: list[float] | None = None,
    progress: bool = True,
) -> tuple[WaveController, list[dict[str, float]]]:
    """Tune a `WaveController` on `env_id` by CMA-ES.

    Generation g scores every candidate on the same `episodes` reset seeds (SEARCH_SEED + g * episodes
    + i), so candidates are ranked on common targets.

    Returns:
        The distribution's mean after the last generation, and per generation its best and mean return.
    """
    try:
        import cma  # lazy: only training a wave expert needs it
    except ModuleNotFoundError:
        raise PbviError(
            "the swimmer6 demonstrator's search needs cma: pip install 'pbvi-bench[dmc]'"
        ) from None

    start = initial if initial is not None else settings["initial"]
    strategy = cma.CMAEvolutionStrategy(
        list(start), settings["sigma0"], {"popsize": settings["popsize"], "seed": seed + 1, "verbose": -9}
    )
    history = []
    bar = tqdm(range(generations), desc=f"CMA-ES on {env_id}", unit="gen", disable=not progress)
    for generation in bar:
        candidates = strategy.ask()
        first = SEARCH_SEED + generation * settings["episodes"]
        scores = [
            float(
                episode_returns(
                    WaveController.from_vector(c), env_id, episodes=settings["episodes"], seed=first
                ).mean()
            )
            for c in candidates
        ]
        strategy.tell(candidates, [-score for score in scores])
        history.append({"generation": generation + 1, "best": max(scores), "mean": float(np.mean(scores))})
        bar.set_postfix(best=f"{max(scores):.0f}", mean=f"{np.mean(scores):.0f}")
    return WaveController.from_vector(strategy.result.xfavorite), history


def _student(env_id: str, policy: dict[str, Any], action_std: float, seed: int) -> Any:
    """A fresh SB3 PPO model on `env_id` whose Gaussian has standard deviation `action_std`."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from pbvi_bench.experts import policy_kwargs

    kwargs = {**policy_kwargs(policy, "PPO"), "log_std_init": float(np.log(action_std))}
    return PPO("MlpPolicy", make_vec_env(env_id, n_envs=1, seed=seed), seed=seed, device="cpu",
               policy_kwargs=kwargs, verbose=0)  # fmt: skip


def _fit(model: Any, inputs: np.ndarray, targets: np.ndarray, settings: dict[str, Any], seed: int) -> float:
    """Fit the student's Gaussian mean to `targets` (mean squared error, Adam); returns the last epoch's loss."""
    policy = model.policy
    actor = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    optimizer = torch.optim.Adam(actor, lr=settings["learning_rate"])
    x, y = torch.as_tensor(inputs, dtype=torch.float32), torch.as_tensor(targets, dtype=torch.float32)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(settings["fit_epochs"]):
        total = 0.0
        for batch in torch.randperm(len(x), generator=generator).split(256):
            mean = policy.action_net(policy.mlp_extractor.forward_actor(policy.extract_features(x[batch])))
            loss = torch.mean((mean - y[batch]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(batch)
    return total / len(x)


def _driver(
    controller: WaveController, student: Any, settings: dict[str, Any], noise: np.random.Generator
) -> Any:
    """The `act` of a DAgger round: the controller with its action noise, or the student's stochastic policy."""

    def act(obs: np.ndarray) -> np.ndarray:
        if student is None:
            mean, std = controller(obs), settings["action_std"]
        else:
            mean, std = student.distribution(obs)
        return mean + std * noise.standard_normal(mean.shape)

    return act


def distill(
    controller: WaveController,
    env_id: str,
    settings: dict[str, Any],
    policy: dict[str, Any],
    *,
    seed: int,
    progress: bool = True,
) -> tuple[Any, Any, list[dict[str, float]]]:
    """Fit a PPO policy to the controller by DAgger.

    Round 0 drives with the controller and its action noise; each later round drives with the student's
    own stochastic policy. The controller labels every state visited, the rounds' states pool, and the
    student is refitted on the pool after each round. Round r's episode i resets with seed
    `DAGGER_SEED + r * dagger_episodes + i`.

    Returns:
        The SB3 model, its observation normalization (the round-0 states' statistics) and per round
        its states, the fit's loss and the driving policy's mean return.
    """
    from pbvi_bench.experts import Expert, Normalization

    model = _student(env_id, policy, settings["action_std"], seed)
    noise = np.random.default_rng([seed, 17])
    observations, normalization, history = [], None, []
    rounds = range(settings["dagger_rounds"])
    for round_ in tqdm(rounds, desc=f"DAgger on {env_id}", unit="round", disable=not progress):
        student = None if normalization is None else Expert(model, normalization)
        drive = _driver(controller, student, settings, noise)
        first = DAGGER_SEED + round_ * settings["dagger_episodes"]
        outcome = rollout(
            drive, env_id, episodes=settings["dagger_episodes"], seed=first, record=True, strict=True
        )
        assert outcome.steps is not None  # record=True
        observations.append(outcome.steps.observations)
        if normalization is None:
            states = outcome.steps.observations
            normalization = Normalization(states.mean(axis=0), states.var(axis=0), 1e-8, 10.0)
        pool = np.concatenate(observations)
        loss = _fit(model, normalization(pool), controller(pool), settings, seed + round_)
        history.append(
            {"round": round_, "states": len(pool), "loss": loss, "return_mean": float(outcome.returns.mean())}
        )
    return model, normalization, history


def summary(returns: np.ndarray) -> dict[str, float]:
    """Mean, median and interquartile mean of returns (swimmer6's are skewed by close targets)."""
    from scipy import stats

    return {"mean": float(np.mean(returns)), "median": float(np.median(returns)),
            "iqm": float(stats.trim_mean(returns, 0.25)), "episodes": int(len(returns))}  # fmt: skip


def train_wave_expert(
    config: Any,
    out_dir: Path,
    env_id: str,
    *,
    evaluation_seed: int,
    evaluation_episodes: int,
    progress: bool = True,
) -> dict[str, Any]:
    """The CMA-ES recipe's run: search the controller, distil it, save the expert folder, judge it.

    The search's length is `config.total_timesteps` environment steps (generations of `popsize` x
    `episodes` episodes); `init_from` starts its mean at that task's committed controller. The
    folder gets `model.zip` and `normalization.npz` (`pbvi_bench.experts.save_expert`);
    `pbvi_bench.expert_training.train_expert`, which calls this, writes `expert.json`.

    Returns:
        What `expert.json` records beyond an SB3 expert's: `best_timesteps` (the search's steps), the
        controller, the search's and DAgger's histories, and `judged`: over `evaluation_episodes` episodes
        from `evaluation_seed` (the expert's own references' count, `pbvi_bench.experts.reference_episodes`), the mean, median and IQM of the controller and of random actions (the
        expert's own, over the same episodes, `train_expert` adds with its returns).

    Raises:
        PbviError: unknown hyperparameters or policy options, a `log_std_init` (the noise is
            `action_std`), a task without a step limit, a budget below one generation, or an
            `init_from` task without a committed wave expert.
    """
    from pbvi_bench.experts import EXPERTS_DIR, expert_name, policy_kwargs, save_expert
    from pbvi_bench.tasks import get_task, max_episode_steps

    settings = settings_of(dict(config.hyperparameters))
    if "log_std_init" in config.policy:
        raise PbviError(
            f"policy option log_std_init={config.policy['log_std_init']!r}: a {ALGORITHM} expert's action "
            f"noise is the hyperparameter action_std (default {SETTINGS['action_std']}); drop log_std_init"
        )
    policy_kwargs(config.policy, "PPO")  # refuse a bad option now, not after the search
    steps = max_episode_steps(get_task(env_id))
    if steps is None:
        raise PbviError(f"{env_id!r} has no step limit; a {ALGORITHM} generation's cost needs one")
    per_generation = settings["popsize"] * settings["episodes"] * steps
    generations = config.total_timesteps // per_generation
    if generations < 1:
        raise PbviError(
            f"total_timesteps={config.total_timesteps} is less than one CMA-ES generation "
            f"({settings['popsize']} x {settings['episodes']} episodes of {steps} steps)"
        )
    initial = None
    if config.init_from:
        source = EXPERTS_DIR / expert_name(config.init_from) / "expert.json"
        recorded = json.loads(source.read_text()).get("controller") if source.exists() else None
        if recorded is None:
            raise PbviError(
                f"init_from={config.init_from!r}: no committed {ALGORITHM} expert at {str(source)!r}"
            )
        initial = WaveController(**recorded).vector()
    torch.manual_seed(config.seed)
    controller, searched = search(
        env_id, settings, generations=generations, seed=config.seed, initial=initial, progress=progress
    )
    model, normalization, dagger = distill(
        controller, env_id, settings, config.policy, seed=config.seed, progress=progress
    )
    save_expert(model, normalization, Path(out_dir))
    return {
        "best_timesteps": generations * per_generation,
        "controller": asdict(controller),
        "search_history": searched,
        "dagger_history": dagger,
        "judged": {
            "seed": evaluation_seed,
            "controller": summary(
                episode_returns(controller, env_id, episodes=evaluation_episodes, seed=evaluation_seed)
            ),
            "random": summary(
                random_policy_returns(env_id, num_episodes=evaluation_episodes, seed=evaluation_seed)
            ),
        },
    }
