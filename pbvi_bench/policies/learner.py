"""What every built-in learner shares: the config keys, data checks, the epoch loop, save and load.

A learner z-scores observations and actions with training statistics, trains its network on
`minibatches` shuffled minibatches per epoch with Adam, and predicts a Gaussian per posterior
sample in action units. Subclasses supply the network (`_build`), one optimization step
(`_train_step`, usually a loss handed to `_descend`) and the z-scored predictive distribution
(`_predict`).

An epoch gathers its shuffled minibatches in one copy and steps Adam without the optimizer's
bookkeeping (`AdamUpdate`): the same numbers for a seed as the per-step indexing and
`torch.optim.Adam.step` they replaced, bit for bit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from pbvi_bench.checks import check_integer, check_number
from pbvi_bench.demonstrations import TIME_FEATURE_SCALE, Demonstrations
from pbvi_bench.errors import PbviError, unknown_name
from pbvi_bench.policies.base import EpochCallback
from pbvi_bench.policies.networks import Standardizer

CONFIG_FILE = "config.json"
STATE_FILE = "state.pt"
TRACE_FILE = "training_trace.json"
PREDICTION_SEED_OFFSET = 2**32
"""The fixed posterior samples of `predictive` are drawn with seed `config.seed + 2**32`."""
PREDICTION_CHUNK = 4096
"""Observations evaluated at once by `predictive` (bounds its memory on large batches)."""


@dataclass(frozen=True)
class LearnerConfig:
    """The config keys every built-in learner has."""

    seed: int = 0
    """seeds the initial weights, the minibatch order and every sampled noise."""
    epochs: int = 5000
    """passes over the training set (the paper: 5000)."""
    minibatches: int = 20
    """minibatches per epoch, B (the paper: 20); the shuffled set is split into B near-equal parts."""
    lr: float = 1e-3
    """Adam learning rate (the paper: 1e-3)."""
    hidden: tuple[int, ...] = (90, 30, 10)
    """hidden layer widths, ReLU (the paper: 90-30-10)."""
    time_feature: bool = False
    """append t·1e-3 (t: the step within the episode) to the observation, as the original code
    did for its learners; in rollouts t counts the `act` calls since `on_reset`."""

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        check_integer("seed", self.seed, minimum=0)
        check_integer("epochs", self.epochs, minimum=1)
        check_integer("minibatches", self.minibatches, minimum=1)
        check_number("lr", self.lr, above=0.0)
        if not isinstance(self.time_feature, bool):
            raise PbviError(f"time_feature must be true or false, got {self.time_feature!r}")
        if not isinstance(self.hidden, tuple) or not self.hidden:
            raise PbviError(f"hidden must be a non-empty list of layer widths, got {self.hidden!r}")
        for width in self.hidden:
            check_integer("each hidden width", width, minimum=1)

    @classmethod
    def keys(cls) -> list[str]:
        """The config keys, in declaration order."""
        return [item.name for item in fields(cls)]

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, learner: str) -> Self:
        """Build a config from keyword values; an unknown key is an error listing the known ones."""
        known = cls.keys()
        for key in values:
            if key not in known:
                raise unknown_name(f"{learner} config key", key, known)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (tuples become lists)."""
        return {
            key: list(value) if isinstance(value, tuple) else value for key, value in asdict(self).items()
        }


def training_arrays(demonstrations: Demonstrations, minibatches: int) -> tuple[np.ndarray, np.ndarray]:
    """Check a training set and return its observations and actions.

    Args:
        demonstrations: anything with `observations: (T, obs_dim)` and `actions: (T, act_dim)`.
        minibatches: B; the set needs at least B steps.

    Returns:
        observations: (T, obs_dim) float64.
        actions: (T, act_dim) float64.

    Raises:
        PbviError: on a missing attribute, a wrong shape, no steps, fewer steps than minibatches,
            or NaN/infinite values.
    """
    arrays = []
    for name in ("observations", "actions"):
        if not hasattr(demonstrations, name):
            raise PbviError(
                f"training data must have `observations` and `actions`, got {type(demonstrations)!r}"
            )
        arrays.append(np.asarray(getattr(demonstrations, name), dtype=np.float64))
    observations, actions = arrays
    if observations.ndim != 2 or actions.ndim != 2:
        raise PbviError(
            f"observations and actions must be 2-D (T, dim), got shapes {observations.shape} and {actions.shape}"
        )
    if observations.shape[0] != actions.shape[0]:
        raise PbviError(f"{observations.shape[0]} observations but {actions.shape[0]} actions")
    if observations.shape[0] == 0 or observations.shape[1] == 0 or actions.shape[1] == 0:
        raise PbviError(f"training data is empty: observations {observations.shape}, actions {actions.shape}")
    if observations.shape[0] < minibatches:
        raise PbviError(f"{observations.shape[0]} training steps are fewer than minibatches={minibatches}")
    for name, values in (("observations", observations), ("actions", actions)):
        if not np.all(np.isfinite(values)):
            raise PbviError(f"training {name} contain NaN or infinite values")
    return observations, actions


def minibatch_indices(
    rng: np.random.Generator, num_steps: int, num_minibatches: int, num_orders: int
) -> list[torch.Tensor]:
    """One epoch's minibatches: shuffle, then split into B near-equal parts (every step used once).

    Args:
        rng: the epoch order's source.
        num_steps: T.
        num_minibatches: B.
        num_orders: independent shuffles (one per ensemble member); 1 for a single network.

    Returns:
        B index tensors, each (size_j,) int64, or (num_orders, size_j) when num_orders > 1.
    """
    if num_orders == 1:
        order = rng.permutation(num_steps)
        return [torch.from_numpy(part) for part in np.array_split(order, num_minibatches)]
    orders = np.stack([rng.permutation(num_steps) for _ in range(num_orders)])
    return [
        torch.from_numpy(np.ascontiguousarray(part))
        for part in np.array_split(orders, num_minibatches, axis=1)
    ]


def epoch_minibatches(
    rng: np.random.Generator,
    observations: torch.Tensor,
    actions: torch.Tensor,
    num_minibatches: int,
    num_orders: int,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """One epoch's minibatches (the order of `minibatch_indices`), as views of one gathered copy.

    The values are those of `observations[indices]` and `actions[indices]` for each index tensor
    of `minibatch_indices(rng, T, num_minibatches, num_orders)`, with one gather per epoch instead
    of two per step.

    Args:
        rng: the epoch order's source (advanced exactly as by `minibatch_indices`).
        observations: (T, obs_dim) float32.
        actions: (T, act_dim) float32.
        num_minibatches: B.
        num_orders: independent shuffles; 1 for a single network.

    Returns:
        B pairs of contiguous views, (size_j, dim) each, or (num_orders, size_j, dim) when
        num_orders > 1.
    """
    parts = minibatch_indices(rng, observations.shape[0], num_minibatches, num_orders)
    order = torch.cat([part.reshape(-1) for part in parts])
    sizes = [part.numel() for part in parts]
    gathered = (values[order].split(sizes) for values in (observations, actions))
    return [
        (x.view(*part.shape, -1), y.view(*part.shape, -1))
        for part, x, y in zip(parts, *gathered, strict=True)
    ]


class AdamUpdate:
    """`torch.optim.Adam.step` for given parameters and gradients, in the optimizer's own state.

    The operations of Adam's single-tensor path (its default on CPU), so the parameters match
    `Adam.step`'s bit for bit, without the optimizer's per-step bookkeeping (hooks, parameter-group
    loops, state lookups): that cost about a tenth of a `bvi` or `dnn` step, run with caches gone
    cold after the network pass. The state is created as `Adam.step` creates it, so the optimizer
    can take over at any step.

    Args:
        optimizer: an Adam without weight decay, amsgrad, maximize, capturable, differentiable or
            fused, holding `parameters` in its first group.
        parameters: the parameters to update, in the order their gradients will be given.

    Raises:
        PbviError: another optimizer or option.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, parameters: tuple[torch.Tensor, ...]) -> None:
        group = optimizer.param_groups[0]
        options = ("weight_decay", "amsgrad", "maximize", "capturable", "differentiable", "fused")
        if type(optimizer) is not torch.optim.Adam or any(group.get(key) for key in options):
            raise PbviError(f"AdamUpdate needs a plain torch.optim.Adam, got {optimizer!r}")
        self.lr, (self.beta1, self.beta2), self.eps = float(group["lr"]), group["betas"], group["eps"]
        self.states = []
        for parameter in parameters:
            state = optimizer.state[parameter]
            if not state:
                state["step"] = torch.tensor(0.0, dtype=torch.get_default_dtype())
                state["exp_avg"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)
            self.states.append((parameter, state["step"], state["exp_avg"], state["exp_avg_sq"]))

    def __call__(self, grads: tuple[torch.Tensor | None, ...]) -> None:
        """One Adam step of each parameter with its gradient (same shape; None: no step); call without grad."""
        beta1, beta2 = self.beta1, self.beta2
        for (parameter, step_t, exp_avg, exp_avg_sq), grad in zip(self.states, grads, strict=True):
            if grad is None:
                continue
            step_t += 1
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            step = step_t.item()
            step_size = self.lr / (1 - beta1**step)
            denom = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add_(self.eps)
            parameter.addcdiv_(exp_avg, denom, value=-step_size)


class Learner:
    """Base of the built-in learners (`bvi`, `dnn`, `mcdropout`, `ensemble`).

    Attributes:
        name: the registry name.
        config: the frozen config.
        training_trace: one record per epoch of the last `fit` (at least `epoch` and `loss`).
    """

    name: ClassVar[str]
    config_class: ClassVar[type[LearnerConfig]]

    def __init__(self, config: LearnerConfig | None = None) -> None:
        config = self.config_class() if config is None else config
        if not isinstance(config, self.config_class):
            raise PbviError(f"{self.name} needs a {self.config_class.__name__}, got {type(config).__name__}")
        self.config = config
        self.training_trace: list[dict[str, float]] = []
        self.standardizer: Standardizer | None = None
        self.model: nn.Module | None = None
        self._optimizer: torch.optim.Optimizer | None = None
        self._adam: AdamUpdate | None = None
        self._trained: tuple[nn.Parameter, ...] = ()
        self._generator: torch.Generator | None = None
        self._clock = 0  # act calls since the last on_reset: t of the time feature in rollouts

    def __repr__(self) -> str:
        fitted = "fitted" if self.model is not None else "not fitted"
        return f"{type(self).__name__}({self.config!r}, {fitted})"

    @property
    def num_orders(self) -> int:
        """Independent minibatch orders per epoch (one per ensemble member)."""
        return 1

    # -- subclass hooks -------------------------------------------------------------------------

    def _build(self, obs_dim: int, act_dim: int) -> nn.Module:
        """A fresh (uninitialized) model holding every trained tensor."""
        raise NotImplementedError

    def _initialize_model(self, generator: torch.Generator, num_steps: int) -> None:
        """Draw the initial parameters of `self.model` from `generator`."""
        raise NotImplementedError

    def _train_step(
        self, observations: torch.Tensor, actions: torch.Tensor, minibatch: int
    ) -> dict[str, torch.Tensor]:
        """One Adam step (`_descend`) on a z-scored minibatch; `minibatch` is j, from 1. Returns detached 0-d stats with `loss`."""
        raise NotImplementedError

    def _summarize_epoch(self, stats: dict[str, list[torch.Tensor]], num_steps: int) -> dict[str, float]:
        """The epoch's trace record from its per-minibatch stats; by default the mean of each."""
        return {key: float(torch.stack(values).double().mean()) for key, values in stats.items()}

    def _finish_fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        """Fit what is estimated after training (noise variances), from the z-scored training set."""

    def _predict(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z-scored (S, batch, act_dim) means and variances at z-scored `observations: (batch, obs_dim)`."""
        raise NotImplementedError

    # -- training -------------------------------------------------------------------------------

    def _initialize(self, observations: np.ndarray, actions: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Fit the z-scoring, build and initialize the model and its optimizer.

        Args:
            observations: (T, obs_dim) float, training observations.
            actions: (T, act_dim) float, training actions.

        Returns:
            The z-scored training set: (T, obs_dim) and (T, act_dim) float32.
        """
        generator = torch.Generator().manual_seed(self.config.seed)
        self.standardizer = Standardizer.from_data(observations, actions)
        self.model = self._build(observations.shape[1], actions.shape[1])
        self._initialize_model(generator, observations.shape[0])
        self._generator = generator
        self._optimizer = torch.optim.Adam(self.model.parameters(), lr=self.config.lr)
        self._trained = tuple(parameter for parameter in self.model.parameters() if parameter.requires_grad)
        self._adam = AdamUpdate(self._optimizer, self._trained)
        self._forget_predictions()
        return self.standardizer.observations(observations), self.standardizer.actions(actions)

    def fit(
        self,
        demonstrations: Demonstrations,
        *,
        on_epoch: EpochCallback | None = None,
        progress: bool = True,
    ) -> Self:
        """Train on `demonstrations`; every statistic (z-scoring, noise variances) comes from them.

        Deterministic on CPU for a given `config.seed`: the initial weights and every sampled noise
        come from a `torch.Generator` seeded with it, the minibatch order from a numpy Generator.

        Args:
            demonstrations: the training split (`observations: (T, obs_dim)`, `actions: (T, act_dim)`).
            on_epoch: called as `on_epoch(epoch)` after each epoch (from 1); a returned dict is
                merged into that epoch's trace record.
            progress: show a tqdm bar (epoch, loss, rate, ETA).

        Returns:
            self, trained.

        Raises:
            PbviError: on empty, mis-shaped or non-finite data, or when the loss becomes non-finite.
        """
        if self.config.time_feature:
            demonstrations = _time_featured(demonstrations)
        observations, actions = training_arrays(demonstrations, self.config.minibatches)
        x, y = self._initialize(observations, actions)
        rng = np.random.default_rng(self.config.seed)
        self.training_trace = []
        self.model.train()
        bar = tqdm(
            range(1, self.config.epochs + 1), desc=f"fit {self.name}", unit="epoch", disable=not progress
        )
        for epoch in bar:
            record = self._train_epoch(x, y, rng, epoch)
            if not math.isfinite(record["loss"]):
                raise PbviError(
                    f"{self.name} training diverged at epoch {epoch}: loss is {record['loss']}; "
                    f"try a lower lr (now {self.config.lr})"
                )
            if on_epoch is not None:
                record.update(on_epoch(epoch) or {})
            self.training_trace.append(record)
            bar.set_postfix(loss=f"{record['loss']:.5g}", refresh=False)
        bar.close()
        self.model.eval()
        with torch.no_grad():
            self._finish_fit(x, y)
        self._forget_predictions()
        return self

    def _train_epoch(
        self, observations: torch.Tensor, actions: torch.Tensor, rng: np.random.Generator, epoch: int
    ) -> dict[str, float]:
        """One epoch: B minibatch steps in the order `rng` draws.

        Args:
            observations: (T, obs_dim) float32, the z-scored training observations.
            actions: (T, act_dim) float32, the z-scored training actions.
            rng: the minibatch order's source.
            epoch: this epoch's number, from 1.

        Returns:
            The epoch's trace record: `epoch` and the keys of `_summarize_epoch`.
        """
        batches = epoch_minibatches(rng, observations, actions, self.config.minibatches, self.num_orders)
        steps = [self._train_step(x, y, minibatch) for minibatch, (x, y) in enumerate(batches, start=1)]
        stats = {key: [step[key] for step in steps] for key in steps[0]}
        return {"epoch": epoch, **self._summarize_epoch(stats, observations.shape[0])}

    def _descend(self, loss: torch.Tensor) -> None:
        """Back-propagate the 0-d `loss` into cleared gradients, then take one Adam step."""
        for parameter in self._trained:
            parameter.grad = None
        loss.backward()
        with torch.no_grad():
            self._adam(tuple(parameter.grad for parameter in self._trained))

    # -- prediction -----------------------------------------------------------------------------

    def _require_fitted(self) -> Standardizer:
        if self.model is None or self.standardizer is None:
            raise PbviError(f"{self.name} policy is not fitted: call fit(demonstrations) or load a saved one")
        return self.standardizer

    def _forget_predictions(self) -> None:
        """Drop cached prediction samples (after the parameters change)."""

    def _z_observations(self, observations: np.ndarray) -> torch.Tensor:
        standardizer = self._require_fitted()
        observations = np.asarray(observations)
        if (
            self.config.time_feature
            and observations.ndim == 2
            and observations.shape[1] == standardizer.obs_dim - 1
        ):
            # an env's observations (a rollout): t is the clock; stored ones carry their own column
            clock = np.full(
                (observations.shape[0], 1), self._clock * TIME_FEATURE_SCALE, dtype=observations.dtype
            )
            observations = np.hstack([observations, clock])
        if observations.ndim != 2 or observations.shape[1] != standardizer.obs_dim:
            hint = " (for one observation pass observations[None])" if observations.ndim == 1 else ""
            raise PbviError(
                f"observations must have shape (batch, {standardizer.obs_dim}), got {observations.shape}{hint}"
            )
        return standardizer.observations(observations)

    def predictive(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian action distribution of each of the S fixed posterior samples.

        Args:
            observations: (batch, obs_dim) float, raw observations.

        Returns:
            means: (S, batch, act_dim) float64 in action units.
            variances: (S, batch, act_dim) float64 in squared action units.
        """
        x = self._z_observations(observations)
        self.model.eval()
        with torch.no_grad():
            means, variances = predict_in_chunks(self._predict, x)
        return self.standardizer.action_means(means), self.standardizer.action_variances(variances)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The mean action over the S posterior samples.

        Args:
            observations: (batch, obs_dim) float, raw observations.

        Returns:
            (batch, act_dim) float32 in action units, not clipped.
        """
        means, _ = self.predictive(observations)
        self._clock += 1
        return means.mean(axis=0).astype(np.float32)

    def on_reset(self, seeds: Any) -> None:
        """New episodes start (the rollout calls this at their reset): the time feature's clock restarts at 0."""
        self._clock = 0

    # -- persistence ----------------------------------------------------------------------------

    def certificate_caveats(self) -> list[str]:
        """How the predictor depends on the certified (training) data beyond Q: its z-scoring and
        variance (`policies.caveats.learner_caveats`); a learner whose certificate is valid overrides it."""
        from pbvi_bench.policies.caveats import learner_caveats  # caveats imports this module's users

        return learner_caveats(self.name, self.config.to_dict())

    def save(self, directory: str | Path) -> Path:
        """Write `config.json` (name and config), `state.pt` (z-scoring and model tensors) and the trace.

        Returns:
            The directory.
        """
        standardizer = self._require_fitted()
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        record = {"name": self.name, "config": self.config.to_dict()}
        (directory / CONFIG_FILE).write_text(json.dumps(record, indent=2) + "\n")
        state = {"standardizer": standardizer.state_dict(), "model": self.model.state_dict()}
        torch.save(state, directory / STATE_FILE)
        (directory / TRACE_FILE).write_text(json.dumps(self.training_trace) + "\n")
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Restore a saved policy exactly (it predicts bit-identically).

        Raises:
            PbviError: when the files are missing or were saved by another learner.
        """
        directory = Path(directory)
        record = read_config_file(directory)
        if record["name"] != cls.name:
            raise PbviError(f"{directory} holds a {record['name']!r} policy, not {cls.name!r}")
        policy = cls(cls.config_class.from_dict(record["config"], learner=cls.name))
        state_path = directory / STATE_FILE
        if not state_path.exists():
            raise PbviError(f"no policy state at {str(state_path)!r}")
        try:
            state = torch.load(state_path, weights_only=True)
        except Exception as error:  # torch raises RuntimeError, UnpicklingError, EOFError, ... on bad bytes
            raise PbviError(
                f"cannot read the policy state {str(state_path)!r} ({_first_sentence(error)}): the file is "
                f"truncated or not one that {cls.__name__}.save wrote; save the policy again"
            ) from None
        try:
            obs_dim, act_dim = (
                state["standardizer"]["obs_mean"].shape[0],
                state["standardizer"]["act_mean"].shape[0],
            )
            policy.standardizer = Standardizer(obs_dim, act_dim)
            policy.standardizer.load_state_dict(state["standardizer"])
            policy.model = policy._build(obs_dim, act_dim)
            policy.model.load_state_dict(state["model"])
        except (KeyError, TypeError, AttributeError, IndexError, RuntimeError) as error:
            raise PbviError(
                f"the policy state {str(state_path)!r} does not fit a {cls.name!r} policy with config "
                f"{str(directory / CONFIG_FILE)!r} ({_first_sentence(error)})"
            ) from None
        policy.model.eval()
        trace_path = directory / TRACE_FILE
        if trace_path.exists():
            policy.training_trace = json.loads(trace_path.read_text())
        return policy


def _time_featured(demonstrations: Any) -> Any:
    """Training data with the time feature column (`Demonstrations.with_time_feature`)."""
    if not isinstance(demonstrations, Demonstrations):
        raise PbviError(
            f"time_feature=true needs Demonstrations (their episode ids give t), got {type(demonstrations).__name__}"
        )
    return demonstrations.with_time_feature()


def predict_in_chunks(
    predict: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]], observations: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply `predict` to blocks of `PREDICTION_CHUNK` rows of `observations: (batch, obs_dim)`.

    Returns:
        means, variances: each (S, batch, act_dim), the blocks joined along the batch.
    """
    parts = [predict(chunk) for chunk in observations.split(PREDICTION_CHUNK)]
    if len(parts) == 1:
        return parts[0]
    return torch.cat([means for means, _ in parts], 1), torch.cat([variances for _, variances in parts], 1)


def _first_sentence(error: BaseException) -> str:
    """`Type: first sentence of the message`, on one line (torch's load errors run to paragraphs)."""
    text = " ".join(str(error).split())
    sentence = text.split(". ")[0].rstrip(".")
    if len(sentence) > 120:
        sentence = sentence[:117] + "..."
    return f"{type(error).__name__}: {sentence}" if sentence else type(error).__name__


def read_config_file(directory: Path) -> dict[str, Any]:
    """The `{"name": ..., "config": {...}}` record of a saved policy folder."""
    path = directory / CONFIG_FILE
    if not path.exists():
        raise PbviError(f"no saved policy at {str(directory)!r}: {CONFIG_FILE} is missing")
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise PbviError(
            f"{str(path)!r} is not a saved policy's JSON record ({_first_sentence(error)})"
        ) from None
    if not isinstance(record, dict) or "name" not in record or not isinstance(record.get("config", {}), dict):
        raise PbviError(f"{str(path)!r} must hold {{'name': ..., 'config': {{...}}}}, got {record!r}")
    record.setdefault("config", {})
    return record
