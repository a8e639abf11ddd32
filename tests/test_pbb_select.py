"""The pre-registered choice among candidates: held-out prior episodes only, ties by the file's order, hand-checked scores."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from candidate_files import candidate_text

from pbvi_bench import bounds
from pbvi_bench.bounded_loss import LOSSES
from pbvi_bench.datasets import Demonstrations
from pbvi_bench.errors import PbviError
from pbvi_bench.policies.pbb import PbbConfig, PbbPolicy
from pbvi_bench.policies.pbb_candidates import read_candidates
from pbvi_bench.policies.pbb_select import Selection, prior_settings, select_candidate

TINY = {"epochs": 3, "minibatches": 3, "hidden": [8]}
DEFAULT = LOSSES["default"]
ENTRIES = [
    ("f-quad", {"prior_std": 0.003, "prior_fraction": 0.5, **TINY}, "default", "kl"),  # 0: ties with 1
    ("f-quad", {"prior_std": 0.03, "prior_fraction": 0.5, **TINY}, "default", "kl"),  # 1
    ("f-quad", {"prior_std": 0.003, "prior_fraction": 0.25, **TINY}, "default", "kl"),  # 2: episodes 0-1
    (
        "f-quad",
        {"prior_std": 0.003, "prior_fraction": 0.5, "prior_holdout": 0.0, **TINY},
        "default",
        "kl",
    ),  # 3
    ("f-quad", {"prior_std": 0.003, "prior_fraction": 0.5, **TINY}, "expert-calibrated", "bernstein"),  # 4
]
"""Priors on episodes 0-3 (held out: 3) and 0-1 (held out: 1) of 8; every certificate split lies in episodes 4-7."""


@pytest.fixture
def data() -> Demonstrations:
    return Demonstrations.synthetic(num_episodes=8, steps=40, obs_dim=3, act_dim=2, seed=5)


@pytest.fixture
def candidates(tmp_path):
    path = tmp_path / "Swimmer-v0.toml"
    path.write_text(candidate_text("pbvi/Swimmer-v0", ENTRIES))
    return read_candidates(path, "pbvi/Swimmer-v0")


def _poisoned(data: Demonstrations, episodes: list[int], value: float) -> Demonstrations:
    """`data` with the observations and actions of `episodes` set to `value` (NaN, or a huge number).

    The values are written after the copy is built, which would refuse NaN: whatever reads them sees them.
    """
    poisoned = dataclasses.replace(data, observations=data.observations.copy(), actions=data.actions.copy())
    mask = np.isin(data.episode_ids, episodes)
    poisoned.observations[mask], poisoned.actions[mask] = value, value
    return poisoned


def test_each_candidate_is_scored_by_its_prior_on_its_held_out_prior_episodes(candidates, data):
    selection = select_candidate(candidates, data, DEFAULT, "kl")
    scores = selection.scores
    assert [score.index for score in scores] == list(range(5))
    # the score by hand: the prior of candidate 0, trained alone, at its held-out episode's best epoch
    prior = PbbPolicy(PbbConfig(prior_fraction=0.5, seed=0, **TINY)).train_prior(
        data, loss=DEFAULT, progress=False
    )
    risk = min(record["holdout_risk"] for record in prior)
    assert scores[0].holdout_risk == risk and scores[0].certified_steps == 4 * 40
    assert scores[0].score == bounds.seeger_bound(risk, math.log(5), 160, 0.025)
    assert (
        scores[2].certified_steps == 6 * 40
    )  # 6 certificate episodes times the 2 prior episodes' mean length
    assert scores[3].score is None and scores[3].note == "no held-out prior episodes"
    assert (
        scores[4].score is None
        and scores[4].note == "not on this protocol (expert-calibrated loss, bernstein step)"
    )
    # sigma_P cannot be told apart on the prior's episodes: the same score, and the first listed wins
    assert scores[1].score == scores[0].score
    best = min(score.score for score in scores if score.score is not None)
    assert selection.chosen == next(score.index for score in scores if score.score == best)
    assert (selection.num_candidates, selection.seed, selection.monte_carlo) == (5, 0, "kl")


def test_ties_go_to_the_first_candidate_in_the_file(tmp_path, data):
    entries = [
        ("f-quad", {"prior_std": sigma, "posterior_lr": lr, **TINY}, "default", "kl")
        for sigma, lr in ((0.1, 1e-4), (0.003, 1e-3), (0.03, 1e-3))
    ]
    chosen = []
    for order in (entries, entries[::-1]):
        path = tmp_path / "Swimmer-v0.toml"
        path.write_text(candidate_text("pbvi/Swimmer-v0", order))
        selection = select_candidate(read_candidates(path), data, DEFAULT, "kl")
        assert len({score.score for score in selection.scores}) == 1
        chosen.append(order[selection.chosen])
    assert chosen == [entries[0], entries[-1]]  # the first listed, whichever that is


@pytest.mark.parametrize("value", [np.nan, 1e12])
def test_the_choice_never_reads_a_certificate_split(candidates, data, value):
    clean = select_candidate(candidates, data, DEFAULT, "kl")
    # episodes 4-7 are in every candidate's certificate split
    assert select_candidate(candidates, _poisoned(data, [4, 5, 6, 7], value), DEFAULT, "kl") == clean
    # candidate 2's own certificate split (episodes 2-7) does not reach its score
    poisoned = select_candidate(candidates, _poisoned(data, [2, 3, 4, 5, 6, 7], 1e12), DEFAULT, "kl")
    assert poisoned.scores[2] == clean.scores[2]


def test_the_choice_reads_the_held_out_prior_episodes(candidates, data):
    clean = select_candidate(candidates, data, DEFAULT, "kl")
    garbled = select_candidate(
        candidates, _poisoned(data, [3], 50.0), DEFAULT, "kl"
    )  # candidate 0's held-out episode
    assert garbled.scores[0].holdout_risk > clean.scores[0].holdout_risk
    assert garbled.scores[2] == clean.scores[2]  # candidate 2's prior split is episodes 0-1


def test_the_same_inputs_give_the_same_choice_and_it_round_trips_through_json(candidates, data):
    first = select_candidate(candidates, data, DEFAULT, "kl")
    assert select_candidate(candidates, data, DEFAULT, "kl") == first
    assert Selection.from_dict(json.loads(json.dumps(first.to_dict()))) == first


def test_candidates_that_share_prior_settings_train_the_same_prior(data):
    base = {"prior_std": 0.003, "prior_fraction": 0.5, **TINY}
    variants = [
        {"prior_std": 0.1}, {"posterior_lr": 1e-5}, {"objective": "f-classic"}, {"certificate_samples": 20000},
        {"prior_refit": True}, {"delta": 0.01}, {"num_samples": 3},
    ]  # fmt: skip
    for variant in variants:
        assert prior_settings({**base, **variant}) == prior_settings(base), variant
    for variant in (
        {"prior_fraction": 0.25},
        {"prior_loss": "default"},
        {"prior_holdout": 0.4},
        {"lr": 1e-2},
    ):
        assert prior_settings({**base, **variant}) != prior_settings(base), variant
    # what prior_settings leaves out does not reach the prior: its training is the same, bit for bit
    traces = [
        PbbPolicy(PbbConfig(**{**base, **variant, "prior_refit": False})).train_prior(data, progress=False)
        for variant in ({}, *(v for v in variants if "prior_refit" not in v))
    ]
    assert all(trace == traces[0] for trace in traces)


def test_no_scorable_candidate_on_the_protocol_is_one_line(candidates, data):
    with pytest.raises(PbviError) as error:
        select_candidate(candidates, data, DEFAULT, "bernstein")
    assert "no candidate on the default loss with the bernstein step" in str(error.value)
    assert "\n" not in str(error.value)
