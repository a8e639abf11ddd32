"""The report's DeepMind Control Suite section: Tables 2 and 3's claims checked on the DMC family."""

from __future__ import annotations

import pandas as pd
import pytest

from pbvi_bench.report import claims, frames, tables
from pbvi_bench.tasks import get_task

CHEETAH, LIGHT = "pbvi/dmc-cheetah-run-v0", "pbvi/dmc-cheetah-run-Light-v0"
# (nominal, Light) return per config, three seeds each; normalized = return / 8 (a scale of 800)
RETURNS = {"C1": (40.0, 30.0), "C2": (600.0, 400.0), "C3": (640.0, 420.0), "default": (650.0, 200.0)}


def rows() -> pd.DataFrame:
    records = []
    for config, (nominal, light) in RETURNS.items():
        policy = "dnn" if config == "default" else "bvi"
        for seed in range(3):
            for env, value in ((CHEETAH, nominal), (LIGHT, light)):
                records.append({
                    "task": CHEETAH, "env": env, "env_role": get_task(env).role, "shift_value": get_task(env).shift_value,
                    "policy": policy, "config": config, "seed": seed, "return_mean": value + seed,
                    "normalized_score": (value + seed) / 8.0, "protocol_hash": "p", "protocol": "train[config]",
                    # five paired episodes whose starts cost every policy the same (their mean is 0)
                    "returns": ";".join(repr(value + seed + offset) for offset in (-20.0, -10.0, 0.0, 10.0, 20.0)),
                })  # fmt: skip
    return pd.DataFrame.from_records(records)


def test_the_dmc_pairs_and_tasks_come_from_the_registry():
    assert claims.dmc_nominal_tasks() == ["pbvi/dmc-cheetah-run-v0", "pbvi/dmc-swimmer6-v0"]
    assert claims.dmc_modified_envs() == [
        (CHEETAH, LIGHT),
        ("pbvi/dmc-swimmer6-v0", "pbvi/dmc-swimmer6-Heavy-v0"),
        ("pbvi/dmc-swimmer6-v0", "pbvi/dmc-swimmer6-LongHead-v0"),
    ]
    assert frames.family_of(CHEETAH) == frames.DMC and frames.family_of("pbvi/Swimmer-v0") == frames.GYMNASIUM


def test_the_same_rules_decide_the_dmc_claims():
    frame = rows()
    beats = [claims.beats_dnn(frame, task, env) for task, env in claims.dmc_modified_envs()]
    emphasis = [claims.emphasis_learns(frame, task) for task in claims.dmc_nominal_tasks()]
    # C3 (the headline) beats dnn on the light cheetah by 220, C1 loses by 170, C2 wins by 200; the
    # paper ran no DMC body, so the verdict rests on the direction alone
    assert [b.verdict for b in beats] == ["reproduced", "not tested", "not tested"]
    assert beats[0].difference.value == pytest.approx(220.0) and beats[0].paper_effect is None
    assert [(p.scope.configs, p.verdict) for p in beats[0].parts] == [
        (("C1",), "contradicted"),
        (("C2",), "reproduced"),
    ]
    assert [e.verdict for e in emphasis] == ["held", "not tested"]
    assert [e.estimate.mean for e in emphasis[0].evidence] == pytest.approx([41 / 8, 601 / 8, 641 / 8])
    lines = "\n".join(tables.dmc_section(frame, ([], []), (beats, emphasis)))
    assert "| Ours beats DNN on the modified task | not tested | reproduced |" in lines
    assert "| C1 fails to learn, C2 and C3 learn | not tested | held |" in lines
    assert "dmc-cheetah-run-v0 → dmc-cheetah-run-Light-v0" in lines
    assert "normalized: 5.125 / 75.12 / 80.12" in lines


def test_a_family_whose_places_disagree_is_mixed():
    frame = rows()
    frame.loc[(frame["config"] == "C2") & (frame["env"] == CHEETAH), "normalized_score"] = 10.0
    emphasis = [claims.emphasis_learns(frame, CHEETAH)]
    assert emphasis[0].verdict == "did not hold"
    held = claims.ClaimVerdict(claims.EMPHASIS, 3, claims.Scope(), "held")
    lines = "\n".join(tables.dmc_section(frame, ([], [held]), ([], [*emphasis, held])))
    assert "| C1 fails to learn, C2 and C3 learn | held | mixed |" in lines


def test_the_generalization_figure_is_drawn_per_family(tmp_path):
    from pbvi_bench.report import figures

    frame = rows()
    drawn = figures.generalization_figure(
        frames.in_family(frame, frames.DMC), tmp_path / "dmc.png", family=frames.DMC
    )
    assert "### Generalization (DeepMind Control Suite): reward against the shift" in drawn
    assert (tmp_path / "dmc.png").exists()
    empty = figures.generalization_figure(frames.in_family(frame, frames.GYMNASIUM), tmp_path / "gym.png")
    assert "figure omitted" in empty[-1] and not (tmp_path / "gym.png").exists()
