"""Table 2 under the original code's ways: each way judged on its own rows, never pooled with another's."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pbvi_bench.report import claims, frames, summary, variants
from pbvi_bench.report.text import format_number

ENVS = {
    "pbvi/Swimmer-v0": ("pbvi/SwimmerHeavy-v0", "pbvi/SwimmerLongTorso-v0"),
    "pbvi/HalfCheetah-v0": ("pbvi/HalfCheetahLight-v0",),
}
NOMINAL = {"pbvi/Swimmer-v0": 350.0, "pbvi/HalfCheetah-v0": 5000.0}
BASE = "train[config];episodes=100;envs=8;actions=deterministic;resets=paired:10000+i"


def rows_of(
    marker: str,
    policy: str,
    config: str,
    shifted: dict[str, float],
    *,
    episodes: int = 100,
    overrides: str = "",
    seeds: tuple[int, ...] = (0, 1, 2),
) -> list[dict]:
    """Rows of one (policy, config) under `BASE + marker`: nominal return NOMINAL, shifted return
    `shifted[task]`, each seed s and episode i adding s + i (the same for every policy: paired)."""
    protocol = BASE.replace("episodes=100", f"episodes={episodes}") + marker
    records = []
    for task, envs in ENVS.items():
        for env in (task, *envs):
            level = NOMINAL[task] if env == task else shifted[task]
            for seed in seeds:
                values = [level + seed + i for i in range(episodes)]
                records.append({
                    "task": task, "env": env, "policy": policy, "config": config, "seed": seed,
                    "episodes": episodes, "protocol": protocol, "protocol_hash": f"h{marker}{episodes}{overrides}",
                    "overrides": overrides, "returns": ";".join(map(repr, values)),
                    "return_mean": float(np.mean(values)), "trained": True,
                })  # fmt: skip
    return records


def frame_of(*groups: list[dict]) -> pd.DataFrame:
    return pd.DataFrame([row for group in groups for row in group])


HEADLINE_LOSES = [
    rows_of("", "bvi", "C3", {"pbvi/Swimmer-v0": 10.0, "pbvi/HalfCheetah-v0": 2500.0}),
    rows_of("", "dnn", "default", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 3000.0}),
]
# the original code's ways together: bvi original keeps its return, the code's dnn collapses
ALL_WAYS_WIN = [
    rows_of(
        ";demos=1;inertia=kept", "bvi", "original", {"pbvi/Swimmer-v0": 140.0, "pbvi/HalfCheetah-v0": 2700.0}
    ),
    rows_of(";demos=1;inertia=kept", "dnn", "paper", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 0.0}),
]


def test_variant_columns_read_demos_and_inertia_exactly():
    frame = pd.DataFrame({"protocol": [BASE, BASE + ";demos=1", BASE + ";demos=10;inertia=kept"]})
    found = frames.variant_columns(frame)
    assert found["demos"].tolist() == [0, 1, 10]  # demos=10 is not demos=1
    assert found["inertia"].tolist() == ["recomputed", "recomputed", "kept"]
    assert frames.is_variant(frame).tolist() == [False, True, True]


def test_each_way_is_judged_on_its_own_rows_with_the_headlines_rule():
    frame = frame_of(*HEADLINE_LOSES, *ALL_WAYS_WIN)
    judged = variants.judge_ways(frame)
    headline = judged[variants.WAYS[0]]
    assert [v.verdict for v in headline] == ["contradicted"] * 3
    assert [v.difference.value for v in headline] == pytest.approx([-50.0, -50.0, -500.0])
    together = judged[variants.WAYS[-1]]
    assert (together[0].scope.configs, together[0].difference.seeds) == (("original",), 3)
    assert [v.difference.value for v in together] == pytest.approx([80.0, 80.0, 2700.0])
    assert [v.verdict for v in together] == ["reproduced"] * 3
    # the ways without rows are not tested, never judged from another way's rows
    assert all(v.verdict == "not tested" for v in judged[variants.WAYS[4]])  # kept inertia alone
    assert variants.bringing_back(judged) == [variants.WAYS[-1]]
    retained = {(policy, config): value for policy, config, value in together[2].retained}
    assert retained[("dnn", "paper")].value == pytest.approx(0.0, abs=0.02)
    line = variants.variants_line(judged)
    assert "2 of 8 with rows" in line and variants.WAYS[-1].name in line


def test_rows_of_another_way_or_protocol_never_enter_a_way():
    # demos=10 (not 1), the reduced protocol (10 episodes) and overridden rows: none is the way's
    decoys = [
        rows_of(";demos=10;inertia=kept", "bvi", "original", {"pbvi/Swimmer-v0": 0.0, "pbvi/HalfCheetah-v0": 0.0}),
        rows_of(";demos=10;inertia=kept", "dnn", "paper", {"pbvi/Swimmer-v0": 300.0, "pbvi/HalfCheetah-v0": 5000.0}),
        rows_of(";demos=1;inertia=kept", "bvi", "original", {"pbvi/Swimmer-v0": 0.0, "pbvi/HalfCheetah-v0": 0.0},
                episodes=10),
        rows_of(";demos=1;inertia=kept", "dnn", "paper", {"pbvi/Swimmer-v0": 300.0, "pbvi/HalfCheetah-v0": 5000.0},
                episodes=10),
        rows_of("", "bvi", "C3", {"pbvi/Swimmer-v0": 300.0, "pbvi/HalfCheetah-v0": 5000.0}, overrides="epochs=300"),
    ]  # fmt: skip
    frame = frame_of(*HEADLINE_LOSES, *ALL_WAYS_WIN, *decoys)
    judged = variants.judge_ways(frame)
    assert [v.difference.value for v in judged[variants.WAYS[-1]]] == pytest.approx([80.0, 80.0, 2700.0])
    assert [v.difference.value for v in judged[variants.WAYS[0]]] == pytest.approx([-50.0, -50.0, -500.0])


def test_a_way_short_of_the_papers_effect_is_contradicted_and_a_partial_one_is_named():
    partial = [
        rows_of(";demos=1", "bvi", "C3", {"pbvi/Swimmer-v0": 90.0, "pbvi/HalfCheetah-v0": 4600.0}),
        rows_of(";demos=1", "dnn", "default", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 1900.0}),
    ]
    judged = variants.judge_ways(frame_of(*HEADLINE_LOSES, *partial))
    demos_1 = judged[variants.WAYS[3]]
    # +30 on Swimmer admits nothing but +30 (every seed and episode the same): short of the paper's +71
    assert [v.verdict for v in demos_1] == ["contradicted", "contradicted", "reproduced"]
    assert all("effect size" in v.reason for v in demos_1[:2])
    assert variants.bringing_back(judged) == []
    line = variants.variants_line(judged)
    assert "none reproduces Table 2 on every env" in line
    assert "reproduced on some envs under 1 demonstration (HalfCheetahLight-v0)" in line


def test_judged_compares_with_the_dnn_config_asked_for():
    frame = frame_of(*ALL_WAYS_WIN)
    rows = frame[frames.variant_columns(frame)["demos"] == 1]
    verdict = claims.judged(rows, "pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "original", 2634.0,
                            against=("dnn", "paper"))  # fmt: skip
    assert verdict.difference.value == pytest.approx(2700.0)
    default = claims.judged(rows, "pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0", "original", 2634.0)
    assert default.verdict == "not tested"  # no dnn default rows under this way


def test_a_way_with_fewer_demonstrations_has_the_experts_retained_fraction_on_its_physics():
    experts = [
        rows_of("", "expert", "default", {"pbvi/Swimmer-v0": 140.0, "pbvi/HalfCheetah-v0": 2500.0}, seeds=(0,)),
        rows_of(";inertia=kept", "expert", "default", {"pbvi/Swimmer-v0": 35.0, "pbvi/HalfCheetah-v0": 500.0},
                seeds=(0,)),
    ]  # fmt: skip
    one_demo_fits = [
        rows_of(";demos=1", "bvi", "C3", {"pbvi/Swimmer-v0": 90.0, "pbvi/HalfCheetah-v0": 4600.0}),
        rows_of(";demos=1", "dnn", "default", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 1900.0}),
        rows_of(";inertia=kept", "bvi", "C3", {"pbvi/Swimmer-v0": 90.0, "pbvi/HalfCheetah-v0": 4600.0}),
        rows_of(";inertia=kept", "dnn", "default", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 1900.0}),
    ]
    judged = variants.judge_ways(frame_of(*HEADLINE_LOSES, *ALL_WAYS_WIN, *one_demo_fits, *experts))

    def expert(way: variants.Way) -> list[float]:
        return [dict(((p, c), r) for p, c, r in v.retained)[("expert", "default")].value for v in judged[way]]

    def fraction(shifted: float, task: str) -> float:  # episodes add 0..99: their mean adds 49.5
        return (shifted + 49.5) / (NOMINAL[task] + 49.5)

    swimmer, cheetah = "pbvi/Swimmer-v0", "pbvi/HalfCheetah-v0"
    recomputed = [fraction(140.0, swimmer)] * 2 + [fraction(2500.0, cheetah)]
    kept_physics = [fraction(35.0, swimmer)] * 2 + [fraction(500.0, cheetah)]
    one_demo, kept, together = (variants.WAYS[3], variants.WAYS[4], variants.WAYS[-1])
    assert expert(one_demo) == pytest.approx(recomputed)
    assert expert(kept) == pytest.approx(kept_physics)
    assert expert(together) == pytest.approx(kept_physics)


def demonstrations_row(frame: pd.DataFrame) -> str:
    """The deviations table's row of the number of demonstrations (its effect: dnn `--demos 1` on HalfCheetahLight)."""
    table = "\n".join(summary.deviations_section(frame))
    return next(line for line in table.splitlines() if line.startswith("| Demonstrations"))


def test_a_deviations_measured_effect_pairs_reference_protocol_rows_only():
    demos_1 = rows_of(";demos=1", "dnn", "default", {"pbvi/Swimmer-v0": 60.0, "pbvi/HalfCheetah-v0": 1900.0})
    # decoys listed first, so that a rule pairing them would take them: overridden rows on both sides, and
    # rows of another protocol (stochastic actions) than the reference's
    overridden = [
        rows_of(";demos=1", "dnn", "default", {"pbvi/Swimmer-v0": 0.0, "pbvi/HalfCheetah-v0": 0.0},
                overrides="epochs=300"),
        rows_of("", "dnn", "default", {"pbvi/Swimmer-v0": 0.0, "pbvi/HalfCheetah-v0": 9000.0},
                overrides="epochs=300"),
    ]  # fmt: skip
    stochastic = rows_of(";demos=1", "dnn", "default", {"pbvi/Swimmer-v0": 0.0, "pbvi/HalfCheetah-v0": 100.0})
    for row in stochastic:
        row["protocol"] = row["protocol"].replace("deterministic", "stochastic")
    frame = frame_of(*overridden, stochastic, *HEADLINE_LOSES, demos_1)
    line = demonstrations_row(frame)
    # 1900 - 3000 on every seed and episode: the interval is the point
    assert f"{format_number(-1100.0)} [{format_number(-1100.0)}, {format_number(-1100.0)}]" in line
    assert "HalfCheetahLight-v0 (3 × 100)" in line
    only_decoys = frame_of(*overridden, stochastic, *HEADLINE_LOSES)
    assert "no rows yet" in demonstrations_row(only_decoys)
