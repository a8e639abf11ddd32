"""Report: the paper's tables beside ours, claims, figures, determinism and bad folders."""

from __future__ import annotations

import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pbvi_bench import bounds, policies, report
from pbvi_bench.errors import PbviError
from pbvi_bench.leaderboard import append_rows
from pbvi_bench.metrics import bootstrap_ci
from pbvi_bench.report import (
    FIGURE_FILES,
    REPORT_FILE,
    Estimate,
    claims,
    figures,
    format_estimate,
    format_number,
    frames,
    paper,
    plot_trace,
    sentences,
    write_report,
)
from pbvi_bench.tasks import get_task

COMMITTED = Path(__file__).resolve().parents[1] / "leaderboard"

# A fixture leaderboard: two tasks, bvi C1-C3 and dnn, 3 seeds, nominal + modified + two ladder envs.
FIXTURE_TASKS = {
    "pbvi/Swimmer-v0": {
        "envs": ("pbvi/SwimmerHeavy-v0", "pbvi/SwimmerTorso2-v0", "pbvi/SwimmerTorso6-v0"),
        "dims": 2,
        "scale": 300.0,
    },
    "pbvi/HalfCheetah-v0": {
        "envs": (
            "pbvi/HalfCheetahLight-v0",
            "pbvi/HalfCheetahBackLeg0.4-v0",
            "pbvi/HalfCheetahBackLeg1.5-v0",
        ),
        "dims": 6,
        "scale": 5000.0,
    },
}
FIXTURE_POLICIES = (("bvi", "C1"), ("bvi", "C2"), ("bvi", "C3"), ("dnn", "default"))
SEEDS = (0, 1, 2)
# fraction of the task's scale each policy earns: (nominal, shifted)
SHARES = {"C1": (0.05, 0.02), "C2": (0.9, 0.5), "C3": (0.96, 0.45), "default": (0.97, 0.1)}
WEIGHTS = {"C1": 1.0, "C2": 1e6, "C3": 1e12}
EPISODE_OFFSETS = tuple(40.0 * k for k in (-4.5, -3.5, -2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 3.5, 4.5))
REASON = "input/output z-scoring fitted on the certified split; predictive variance from the training actions"
ASSUMPTION = (
    "the 10000 training steps are i.i.d. draws from the data distribution (steps within an episode are not "
    "independent); the prior was fixed before seeing them; the 100 posterior samples are i.i.d. draws from Q; "
    "loss = bounded Gaussian NLL per step"
)


def fixture_return(task: str, env: str, config: str, seed: int) -> float:
    share = SHARES[config][0 if env == task else 1]
    return share * FIXTURE_TASKS[task]["scale"] + 3.0 * seed


def fixture_rows(task: str) -> list[dict]:
    spec = FIXTURE_TASKS[task]
    dims = spec["dims"]
    rows = []
    for policy, config in FIXTURE_POLICIES:
        for seed in SEEDS:
            for env in (task, *spec["envs"]):
                env_spec = get_task(env)
                value = fixture_return(task, env, config, seed)
                row = {
                    "run_id": f"run-{task.split('/')[1]}-{policy}-{config}",
                    "time": "2025-01-01T00:00:00Z",
                    "task": task,
                    "env": env,
                    "env_role": env_spec.role,
                    "shift_value": env_spec.shift_value,
                    "policy": policy,
                    "config": config,
                    "config_hash": f"hash-{config}",
                    "overrides": "epochs=300" if config == "C1" else "",
                    "seed": seed,
                    "episodes": 10,
                    "failed_episodes": 0,
                    "return_mean": value,
                    # ten paired episodes: each start costs every policy the same (the offsets' mean is 0)
                    "returns": ";".join(repr(value + offset) for offset in EPISODE_OFFSETS),
                    "return_std": 5.0,
                    "normalized_score": 100.0 * value / spec["scale"],
                    "score_reference": task,
                    "validation_steps": 2000,
                    "nll_gibbs": 1.0 + 0.1 * seed + (0.5 if policy == "dnn" else 0.0),
                    "nll_gibbs_per_dim": ";".join(["0.5"] * dims),
                    "pbvi_bench_version": "0.1.0",
                    "git_commit": "abc123",
                }
                if policy == "bvi":
                    risk = 0.30 if env == task else 0.75 if env_spec.role == "paper-shift" else 0.45
                    bound = 0.50 + 0.01 * seed
                    nll_paper = dims * report.NLL_CONSTANT_PER_DIM + 0.01 * seed
                    weight = WEIGHTS[config]
                    # λ times the NLL plus s²/2 = (100 + λ)/2: the margin per λ is ½ + 50/λ
                    paper_bound = weight * nll_paper + (100.0 + weight) / 2
                    comparison = bounds.compare_paper_bound(paper_bound, nll_paper, weight)
                    valid = config == "C3"  # as if C3's predictor were data-free: both kinds of row
                    row.update(
                        nll_paper_units=nll_paper,
                        paper_bound=paper_bound,
                        paper_bound_lambda=weight,
                        paper_bound_holds=comparison.holds,
                        paper_bound_margin=comparison.margin,
                        cert_bound=bound,
                        cert_bound_episodes=0.8,
                        cert_risk_train=0.25,
                        cert_risk_val=risk,
                        cert_valid=valid,
                        cert_invalid_reason=None if valid else REASON,
                        cert_bound_holds=risk <= bound if valid else None,
                        cert_gap=bound - risk,
                        cert_kl=120.0,
                        cert_assumption=ASSUMPTION,
                        # as if C1's and C2's rows predated the column
                        cert_effective_steps=900.0 + 100 * seed if config == "C3" else None,
                        heldout_bound=risk + 0.05,
                        trace_r_paper=1.0,
                    )
                rows.append(row)
    return rows


def write_trace(path: Path, *, with_cert: bool, monitor: str = "cert_monitor") -> None:
    """A trace whose paper bound is -ELBO / T + 50.5 (so r = 1), as at C1; `monitor` names its monitor column."""
    epochs = np.arange(0, 50, dtype=float)
    steps = 10_000
    nll = 3.3 + 5.0 * np.exp(-epochs / 10.0)
    kl = 200.0 + 2.0 * epochs
    elbo = -(kl + steps * nll)
    frame = pd.DataFrame({"epoch": epochs.astype(int), "loss": -elbo, "elbo": elbo, "kl": kl, "nll_train": nll,
                          "paper_bound": -elbo / steps + 50.5})  # fmt: skip
    if with_cert:
        frame[monitor] = np.where(epochs % 10 == 0, 0.9 - 0.005 * epochs, np.nan)
    frame.to_csv(path, index=False)


def make_leaderboard(folder: Path, *, traces: bool = True) -> Path:
    for task in FIXTURE_TASKS:
        append_rows(folder, task, fixture_rows(task))
    if traces:
        (folder / "traces").mkdir()
        # written before the monitor's rename: the report reads its old name
        write_trace(
            folder / "traces" / "run-Swimmer-v0-bvi-C3-seed0.csv", with_cert=True, monitor="cert_bound"
        )
        write_trace(folder / "traces" / "run-HalfCheetah-v0-bvi-C1-seed0.csv", with_cert=False)
    return folder


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, str]:
    folder = make_leaderboard(tmp_path_factory.mktemp("leaderboard"))
    path = write_report(folder)
    return path, path.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def board_rows(built) -> pd.DataFrame:
    """The fixture leaderboard's rows as the report reads them (one protocol per cell)."""
    path, _ = built
    return frames.one_protocol(frames.load(path.parent))[0]


def section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end != -1 else len(text)]


def table_row(text: str, *cells: str) -> str:
    prefix = "| " + " | ".join(cells) + " |"
    matches = [line for line in text.splitlines() if line.startswith(prefix)]
    assert len(matches) == 1, f"expected one row starting {prefix!r}, found {matches!r}"
    return matches[0]


def test_ratio_estimate_pools_each_seed_once_and_refuses_a_non_positive_reference():
    from pbvi_bench.report.stats import ratio_estimate
    from pbvi_bench.stats import ratio_ci

    rows = pd.DataFrame({"seed": [0, 0, 1], "return_mean": [1.0, 3.0, 4.0]})  # seed 0's value: 2
    reference = pd.DataFrame({"seed": [0, 1, 2], "return_mean": [2.0, 4.0, 6.0]})
    share = ratio_estimate(rows, reference, "return_mean")
    assert share.mean == pytest.approx(3.0 / 4.0) and (share.count, share.seeds) == (2, 2)
    assert (share.low, share.high) == ratio_ci([2.0, 4.0], [2.0, 4.0, 6.0], seed=0)
    assert ratio_estimate(rows, reference.assign(return_mean=[2.0, 0.0, 6.0]), "return_mean") is None
    assert ratio_estimate(rows.assign(return_mean=math.nan), reference, "return_mean") is None


def cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def test_format_number_and_estimate_by_hand():
    assert format_number(5905.3) == "5905"
    assert format_number(25.987) == "25.99"
    assert format_number(0.41234) == "0.412"
    assert format_number(5e11) == "5e+11"
    assert format_number(-18.0) == "-18"
    assert format_number(None) == format_number(math.nan) == "–"
    assert format_estimate(Estimate(2.0, 1.5, 2.5, 3, 3)) == "2 [1.5, 2.5]"
    assert format_estimate(Estimate(2.0, 2.0, 2.0, 1, 1)) == "2 (1 seed)"
    assert format_estimate(None) == "–"


def test_report_has_every_section(built):
    path, text = built
    assert path.name == REPORT_FILE and path.parent.name.startswith("leaderboard")
    for heading in ("## Per task", "## Deviations from the paper", "## Table 1:", "## Table 2:", "## Table 3:",
                    "## The certified bound beside the paper's heuristic bound", "## Leaderboard per task",
                    "### Swimmer-v0", "### HalfCheetah-v0", "## Figures", "## Provenance"):  # fmt: skip
        assert heading in text, heading
    first_screen = text[: text.index("## Per task")].splitlines()
    assert first_screen[0] == "# pbvi-bench report" and len(first_screen) <= 50
    # the other configs' Table 2 verdicts: a table of their own, a row per (modified env, config)
    beside = "\n".join(
        first_screen[first_screen.index("| where | here: bvi − dnn (seeds × episodes) | verdict | why |") :]
    )
    assert (
        cells(table_row(beside, "SwimmerHeavy-v0", "bvi C2 − dnn: +120 [+120, +120] (3 × 10)"))[2]
        == "reproduced"
    )
    assert cells(table_row(beside, "HalfCheetahLight-v0", "bvi C1 − dnn: –"))[2] == "not tested"
    assert "bvi C3" not in beside  # the headline's config is the table above
    assert text.index("## Provenance") > text.index("## Figures")  # provenance last


def test_report_holds_the_papers_numbers(built):
    _, text = built
    table1 = section(text, "## Table 1:")
    for row in paper.TABLE1:
        assert f"| {row.row} | C1 | 1 | {row.nll:g} | {row.bound:g} |" in table1
        assert f"| {row.row} | C2 | 10⁶ | {row.c2.risk} | {row.c2.bound} |" in table1
        c3 = f"| {row.row} | C3 | 10¹² | {row.c3.risk:g} | {row.c3.bound:g} | – |"  # too few digits for a margin
        assert c3 in table1
    assert "| 70.7 |" in table1 and "| 111.91 |" in table1
    # the paper's own margins (bound − l_X)/λ: half a nat at C2, and its Humanoid C2 risk above its bound
    assert cells(table_row(table1, "Swimmer", "C2"))[5] == "0.5"
    assert cells(table_row(table1, "Humanoid", "C2"))[5] == "-10.48"
    assert cells(table_row(table1, "Swimmer", "C1"))[5] == "51.08"
    assert (
        "In the paper's own tables λ·NLL exceeds the bound for Humanoid C2 (a negative paper margin)."
        in table1
    )
    table2 = section(text, "## Table 2:")
    for number in ("322", "133", "327", "62", "5905", "2616", "5833", "-18"):
        assert f"| {number} |" in table2, number
    assert "what the original code ran" in table2 and "SwimmerLongTorso-v0" in table2
    table3 = section(text, "## Table 3:")
    row = cells(table_row(table3, "Walker2d"))
    assert row[1] == "-29" and row[3] == "6057" and row[5] == "6054"
    assert cells(table_row(table3, "Humanoid"))[1:7:2] == ["167", "926", "1938"]


def test_report_shows_means_computed_from_the_fixture(built):
    _, text = built
    values = np.array([fixture_return("pbvi/Swimmer-v0", "pbvi/Swimmer-v0", "C3", s) for s in SEEDS])
    assert values.mean() == pytest.approx(291.0)  # 0.96 * 300 + 3 * mean(0, 1, 2)
    low, high = bootstrap_ci(values, seed=report.BOOTSTRAP_SEED)
    expected = f"291 [{format_number(low)}, {format_number(high)}]"
    table3 = section(text, "## Table 3:")
    swimmer = cells(table_row(table3, "Swimmer"))
    assert swimmer[6] == expected  # ours C3
    normalized = [100 * (SHARES[c][0] * 300 + 3) / 300 for c in ("C1", "C2", "C3")]
    assert (
        swimmer[7] == " / ".join(format_number(v) for v in normalized) == "6 / 91 / 97"
    )  # normalized scores
    # Table 1: NLL near d·½ln(2π·100), bound 50.5 above it, all rows hold
    table1 = section(text, "## Table 1:")
    row = cells(table_row(table1, "Swimmer", "C1"))
    assert row[6] == "3" and row[7].startswith("6.453 [") and row[8].startswith("56.95 [")
    assert row[9] == "50.5 [50.5, 50.5]" and row[10] == "3/3"
    assert row[11] == "2" and row[12] == format_number(2 * report.NLL_CONSTANT_PER_DIM) == "6.443"
    # C2's bound is printed λ-scaled; its margin per λ is ½ + 50/λ
    c2 = cells(table_row(table1, "Swimmer", "C2"))
    assert c2[2] == "10⁶" and c2[7].startswith("6.453 [") and c2[8].startswith("6.95e+06 [")
    assert c2[9] == "0.5 [0.5, 0.5]" and c2[10] == "3/3"


def test_tasks_never_run_show_dashes(built):
    _, text = built
    table1 = section(text, "## Table 1:")
    for config in ("C1", "C2", "C3"):
        ant = cells(table_row(table1, "Ant", config))
        assert ant[6:11] == ["–"] * 5 and ant[11] == "8"  # d from the known action dims
    paper_numbers = cells(table_row(table1, "Ant", "C1"))[3:6]
    assert paper_numbers == ["25.99", "78.79", "52.8"]  # the paper's numbers stay
    humanoid = cells(table_row(section(text, "## Table 3:"), "Humanoid"))
    assert humanoid[2:7:2] == ["–", "–", "–"] and humanoid[7] == "– / – / –"


def test_paper_numbers_are_data_that_name_their_table_and_row():
    assert paper.PAPER_FILE.name == "paper.toml" and paper.PAPER_FILE.is_file()
    assert [(row.table, row.row, row.task) for row in paper.TABLE1][:2] == [
        ("Table 1", "Ant", "pbvi/Ant-v0"),
        ("Table 1", "HalfCheetah", "pbvi/HalfCheetah-v0"),
    ]
    swimmer = paper.TABLE2[0]
    assert (swimmer.table, swimmer.row, swimmer.ours_modified, swimmer.dnn_modified) == (
        "Table 2",
        "Swimmer",
        133,
        62,
    )
    assert [m.env for m in swimmer.modified_envs] == ["pbvi/SwimmerHeavy-v0", "pbvi/SwimmerLongTorso-v0"]
    assert paper.EMPHASIS_CONFIGS == ("C1", "C2", "C3")
    assert all(row.table == "Table 3" and len(row.rewards) == 3 for row in paper.TABLE3)
    # the likelihood variance and the epochs are the bvi config's, not a second copy
    bvi = policies.load_config("bvi")
    assert (bvi["likelihood_variance"], bvi["epochs"]) == (paper.LIKELIHOOD_VARIANCE, paper.EPOCHS)
    assert bvi["likelihood_variance"] == 100.0
    assert math.isclose(report.NLL_CONSTANT_PER_DIM, 3.2215, abs_tol=1e-4)


def test_the_bound_claim_held_in_every_nominal_bvi_row(board_rows):
    verdict = claims.bound_always_holds(board_rows)
    assert (verdict.claim, verdict.table, verdict.verdict) == (claims.BOUND_HOLDS, 1, "held")
    assert verdict.scope == claims.Scope(task=None, env=None, configs=("C1", "C2", "C3"))
    assert [(part.scope.task, part.scope.configs, part.verdict) for part in verdict.parts] == [
        (task, (config,), "held")
        for task in ("pbvi/HalfCheetah-v0", "pbvi/Swimmer-v0")
        for config in ("C1", "C2", "C3")
    ]
    checks = [item for part in verdict.parts for item in part.evidence]
    assert {(item.policy, item.column, item.rows, item.failed) for item in checks} == {
        ("bvi", "paper_bound_holds", 3, 0)
    }


def test_a_row_above_the_bound_makes_the_bound_claim_fail(board_rows):
    rows = board_rows.copy()
    failing = (rows["task"] == rows["env"]) & (rows["task"] == "pbvi/Swimmer-v0") & (rows["config"] == "C2")
    rows.loc[failing & (rows["seed"] == 1), "paper_bound_holds"] = False
    verdict = claims.bound_always_holds(rows)
    assert verdict.verdict == "did not hold"
    failed = [part for part in verdict.parts if part.verdict == "did not hold"]
    assert [(part.scope.task, part.scope.configs, part.evidence[0].failed) for part in failed] == [
        ("pbvi/Swimmer-v0", ("C2",), 1)
    ]
    assert sentences.bound_always_holds(verdict) == (
        "did not hold here: λ·NLL exceeds the bound in 1 of 18 `bvi` rows (Swimmer-v0 C2)"
    )
    assert claims.bound_always_holds(rows[rows["policy"] != "bvi"]).verdict == "not tested"


def test_the_emphasis_claim_held_where_c1_failed_and_c2_c3_learned(board_rows):
    verdicts = claims.emphasis_learns_everywhere(board_rows)
    assert [v.scope.task for v in verdicts] == [row.task for row in paper.TABLE3]
    by_task = {v.scope.task: v for v in verdicts}
    swimmer = by_task["pbvi/Swimmer-v0"]
    assert swimmer.verdict == "held" and by_task["pbvi/HalfCheetah-v0"].verdict == "held"
    assert swimmer.scope == claims.Scope("pbvi/Swimmer-v0", "pbvi/Swimmer-v0", ("C1", "C2", "C3"))
    assert [(e.config, e.column) for e in swimmer.evidence] == [
        (c, "normalized_score") for c in ("C1", "C2", "C3")
    ]
    assert [e.estimate.mean for e in swimmer.evidence] == pytest.approx([6.0, 91.0, 97.0])
    ant = by_task["pbvi/Ant-v0"]
    assert ant.verdict == "not tested" and all(e.estimate is None for e in ant.evidence)


def test_table2_judges_c3_paired_against_the_papers_effect_and_puts_the_others_beside_it(board_rows):
    verdicts = claims.beats_dnn_everywhere(board_rows)
    assert [(v.scope.task, v.scope.env) for v in verdicts] == [
        ("pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0"),
        ("pbvi/Swimmer-v0", "pbvi/SwimmerLongTorso-v0"),
        ("pbvi/HalfCheetah-v0", "pbvi/HalfCheetahLight-v0"),
    ]
    heavy, long_torso, light = verdicts
    # Swimmer: C3 0.45 of 300 against dnn's 0.1, the same starts: +105 for every seed and episode
    assert heavy.verdict == "reproduced" and heavy.scope.configs == ("C3",)
    assert (heavy.difference.value, heavy.difference.low, heavy.difference.high) == pytest.approx(
        (105, 105, 105)
    )
    assert heavy.paper_effect == pytest.approx(71.0)
    # C1 ran under another protocol (300 epochs): never paired with dnn's rows
    assert [(p.scope.configs, p.verdict) for p in heavy.parts] == [
        (("C1",), "not tested"),
        (("C2",), "reproduced"),
    ]
    # HalfCheetah: +1750 for certain, short of the paper's +2634
    assert light.verdict == "contradicted" and "effect size" in light.reason and "+2634" in light.reason
    assert long_torso.verdict == "not tested" and long_torso.difference is None
    retained = {(policy, config): value for policy, config, value in heavy.retained}
    assert retained[("bvi", "C3")].value == pytest.approx(
        sum(135 + 3 * s for s in SEEDS) / sum(288 + 3 * s for s in SEEDS)
    )
    assert retained[("expert", "default")] is None  # no expert rows in the fixture


def test_claim_sentences_render_the_verdicts(built, board_rows):
    _, text = built
    first = text[: text.index("## Per task")]
    assert '"The bound always holds" (Table 1): held here, in all 18 `bvi` rows on nominal envs' in first
    assert "uninformative" in section(text, "## Table 1:")
    assert (
        'C1 fails to learn, C2 and C3 learn" (Table 3): held on Swimmer-v0, HalfCheetah-v0; not tested on Ant-v0'
        in first
    )
    heavy_row = cells(table_row(first, "Ours beats DNN on the modified task (2)", "SwimmerHeavy-v0"))
    assert heavy_row[2].startswith("+71 (ours 133 vs DNN 62") and heavy_row[3] == "+105 [+105, +105] (3 × 10)"
    assert heavy_row[4] == "reproduced"
    from pbvi_bench.aggregates import iqm, probability_of_improvement, score_matrix

    scores = score_matrix(board_rows, over="shifts", task="pbvi/Swimmer-v0")
    ladder = next(
        line for line in first.splitlines() if line.startswith("- Swimmer-v0, over its 3 shifted envs")
    )
    assert f"bvi C3 {format_number(iqm(scores['bvi C3']))} [" in ladder
    chance = probability_of_improvement(scores["bvi C3"], scores["dnn default"])
    assert f"P(bvi C3 > dnn) {chance:.2f} [" in ladder and chance == 1.0  # C3 keeps 0.45, dnn 0.1
    heavy, long_torso, _ = claims.beats_dnn_everywhere(board_rows)
    table2 = section(text, "## Table 2:")
    line = next(line for line in table2.splitlines() if line.startswith("- Swimmer-v0 → SwimmerHeavy-v0"))
    assert line.endswith(f'"ours beats DNN on the modified task": {sentences.beats_dnn(heavy)}.')
    assert "bvi C3 − dnn +105 [+105, +105] over 3 seeds × 10 paired episodes: **reproduced**" in line
    assert "beside it: bvi C1 − dnn: not tested" in line
    assert sentences.beats_dnn(long_torso).startswith("bvi C3 − dnn: not tested (no per-episode returns")


def test_certificate_section_quotes_the_assumption_and_shows_dashes_without_posterior(built):
    _, text = built
    cert = section(text, "## The certified bound beside the paper's heuristic bound")
    assert cert.count(ASSUMPTION) == 1
    assert "outside that assumption" in cert
    dnn = cells(table_row(cert, "Swimmer-v0", "Swimmer-v0", "dnn", "default"))
    assert dnn[4] == "3" and set(dnn[5:]) == {"–"}
    nominal = cells(table_row(cert, "Swimmer-v0", "Swimmer-v0", "bvi", "C3"))
    assert nominal[5].startswith("0.51 [") and nominal[8] == "0.3 [0.3, 0.3]"
    assert nominal[6].startswith("1000 [")  # effective steps, beside the steps bound
    assert nominal[10] == "1.7 [1.667, 1.733]"  # tightness: bound (0.50-0.52) / held-out risk (0.3)
    assert (nominal[11], nominal[12]) == ("3/3", "3/3")  # valid, and held
    assert (nominal[13], nominal[14]) == ("–", "–")  # no fresh-episode certificate in the fixture
    assert nominal[18] == "0.5 [0.5, 0.5]"  # the paper bound's margin per λ
    assert nominal[-1] == "yes"
    shifted = cells(table_row(cert, "Swimmer-v0", "SwimmerHeavy-v0", "bvi", "C3"))
    assert shifted[12] == "0/3" and shifted[-1] == "no (shifted env)"
    invalid = cells(table_row(cert, "Swimmer-v0", "Swimmer-v0", "bvi", "C1"))
    assert (invalid[11], invalid[12]) == ("0/3", "–")  # not valid: no verdict, the numbers stay
    assert invalid[5].startswith("0.51 [") and invalid[6] == "–"  # a row before effective steps
    assert f'"{REASON}" (48 rows)' in cert  # C1 and C2: 2 tasks, 3 seeds, 4 envs
    assert "Of the 72 rows with a certified bound, 24 have a valid one" in cert
    assert "assumes the validation steps are i.i.d. draws" in cert


# The fixture has no DeepMind Control Suite rows: that family's figure is omitted with a note.
# the fixture has no DMC rows and no rows of fewer demonstrations: those two figures are omitted
DRAWN_FIGURES = {
    key: name for key, name in FIGURE_FILES.items() if key not in ("dmc_generalization", "demos")
}


def test_figures_are_written_and_embedded(built):
    path, text = built
    assert not (path.parent / FIGURE_FILES["dmc_generalization"]).exists()
    assert not (path.parent / FIGURE_FILES["demos"]).exists()
    assert "No policy has rows for two numbers of demonstrations yet: figure omitted." in text
    dmc = section(text, "### Generalization (DeepMind Control Suite)")
    assert "No rows on a shifted env with a known shift axis: figure omitted." in dmc
    for name in DRAWN_FIGURES.values():
        figure = path.parent / name
        assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"]({name})" in text
    assert "here r = 1.000 for HalfCheetah-v0 bvi C1 seed 0; r = 1.000 for Swimmer-v0 bvi C3 seed 0." in text


def test_regenerating_gives_identical_bytes(built, tmp_path):
    path, _ = built
    names = [REPORT_FILE, *DRAWN_FIGURES.values()]
    before = {name: (path.parent / name).read_bytes() for name in names}
    write_report(path.parent)
    assert {name: (path.parent / name).read_bytes() for name in names} == before
    elsewhere = write_report(make_leaderboard(tmp_path / "copy"))
    assert {name: (elsewhere.parent / name).read_bytes() for name in names} == before


def _drawn(monkeypatch) -> list:
    """The figures the report's figure functions draw, kept instead of saved."""
    kept: list = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: kept.append(fig))
    return kept


def _legend(axis) -> list[str]:
    return [text.get_text() for text in axis.get_legend().get_texts()]


def test_the_certificate_figure_has_a_readable_panel_per_task(monkeypatch):
    # 3 tasks x 14 configs: one legend of 42 entries collapsed the old single panel's axes to nothing
    rows = [
        {"task": f"pbvi/{task}-v0", "env": f"pbvi/{task}-v0", "policy": "pbb" if k else "bvi",
         "config": f"c{k}", "cert_bound": 0.3 + 0.01 * k, "cert_risk_val": 0.25, "cert_valid": bool(k)}
        for task in ("Swimmer", "Hopper", "Ant") for k in range(14)
    ]  # fmt: skip
    rows.append({**rows[1], "env": "pbvi/SwimmerHeavy-v0", "cert_valid": False})  # pbb c1: 1 of 2 valid
    kept = _drawn(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib warns when the layout collapses
        lines = figures.certificate_figure(pd.DataFrame(rows), Path("unused.png"))
        (fig,) = kept
        fig.draw_without_rendering()  # the layout runs at draw time
    assert "](unused.png)" in "\n".join(lines)
    panels = [axis for axis in fig.axes if axis.axison]
    assert [axis.get_title() for axis in panels] == ["Ant-v0", "Hopper-v0", "Swimmer-v0"]
    assert len(fig.axes) == figures.CERTIFICATE_COLUMNS  # one row of three panels, none spare
    swimmer = _legend(panels[2])
    assert "bvi c0 (not valid)" in swimmer and "pbb c1 (1 of 2 valid)" in swimmer and "pbb c13" in swimmer
    assert "shifted env (outside the assumption)" in swimmer and len(swimmer) == 1 + 14 + 1
    assert all(axis.bbox.width > 100 and axis.bbox.height > 100 for axis in panels)
    colors = [tuple(handle.get_color()) for handle in panels[2].get_legend().legend_handles[1:15]]
    assert len(set(colors)) == 14  # each config its own colour


def test_the_profile_figure_draws_only_the_figure_series(board_rows, monkeypatch):
    kept = _drawn(monkeypatch)
    figures.profile_figure(board_rows, Path("unused.png"))
    (fig,) = kept
    labels = {label.split(" (")[0] for axis in fig.axes for label in _legend(axis)}
    assert labels == {"dnn default", "bvi C3"}  # bvi C1 and C2 have rows, but are not among the six
    assert {("dnn", "default"), ("bvi", "C3")} <= set(figures.FIGURE_SERIES)
    assert ("bvi", "C1") not in figures.FIGURE_SERIES
    only_other = board_rows[board_rows["config"].isin(["C1", "C2"])]
    assert "figure omitted" in figures.profile_figure(only_other, Path("unused.png"))[-1]


def test_a_series_keeps_its_colour_whichever_series_have_rows(board_rows, monkeypatch):
    def c3_colors(rows: pd.DataFrame) -> set:
        kept = _drawn(monkeypatch)
        figures.generalization_figure(rows, Path("unused.png"))
        figures.profile_figure(rows, Path("unused.png"))
        colors = set()
        for fig in kept:
            for axis in fig.axes:
                legend = axis.get_legend()
                colors |= {tuple(handle.get_color()) for handle, text in
                           zip(legend.legend_handles, legend.get_texts(), strict=True)
                           if text.get_text().startswith("bvi C3")}  # fmt: skip
        return colors

    both = c3_colors(board_rows)
    alone = c3_colors(board_rows[board_rows["policy"] == "bvi"])
    assert len(both) == 1 and both == alone  # one colour, in both figures, with dnn beside it or not


def test_missing_traces_omit_that_figure_with_a_note(tmp_path):
    folder = make_leaderboard(tmp_path / "board", traces=False)
    (folder / FIGURE_FILES["trace"]).write_bytes(b"stale")
    text = write_report(folder).read_text(encoding="utf-8")
    assert "No traces folder `traces`: figure omitted." in text
    assert not (folder / FIGURE_FILES["trace"]).exists()
    assert (folder / FIGURE_FILES["generalization"]).exists() and (
        folder / FIGURE_FILES["certificate"]
    ).exists()
    shutil.rmtree(folder)


def test_missing_or_empty_folder_is_refused(tmp_path):
    with pytest.raises(PbviError, match="does not exist"):
        write_report(tmp_path / "nowhere")
    with pytest.raises(PbviError, match="has no rows: expected <Task>-v<N>.csv"):
        write_report(tmp_path)
    assert not (tmp_path / REPORT_FILE).exists()


def test_an_unreadable_trace_is_refused_naming_the_file(tmp_path):
    folder = make_leaderboard(tmp_path / "board")
    (folder / "traces" / "run-Swimmer-v0-bvi-C2-seed1.csv").write_text("loss,elbo\n1,2\n")
    with pytest.raises(PbviError, match="run-Swimmer-v0-bvi-C2-seed1.csv.* has no 'epoch' column"):
        write_report(folder)


def test_plot_trace_draws_one_trace_as_the_report_does(tmp_path):
    write_trace(tmp_path / "trace.csv", with_cert=True)
    trace = pd.read_csv(tmp_path / "trace.csv")
    plot_trace(trace, tmp_path / "a.png")
    plot_trace(trace.iloc[::-1], tmp_path / "b.png")  # sorted by epoch first
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    plot_trace(trace[["epoch", "elbo"]], tmp_path / "elbo-only.png")  # a harness trace without the bounds
    assert (tmp_path / "elbo-only.png").stat().st_size > 0
    plot_trace(trace.rename(columns={"cert_monitor": "cert_bound"}), tmp_path / "old.png")  # an older trace
    assert (tmp_path / "old.png").read_bytes() == (tmp_path / "a.png").read_bytes()


def test_header_counts_runs_by_protocol(built):
    _, text = built
    assert "Protocol: of 8 runs, 6 with the config's own values; 2 with `epochs=300`." in text


def test_a_second_protocol_is_left_out_of_the_tables_and_named(tmp_path):
    folder = make_leaderboard(tmp_path / "board", traces=False)
    extra = [
        {**r, "run_id": "run-short", "overrides": "epochs=10", "return_mean": 1.0e6}
        for r in fixture_rows("pbvi/Swimmer-v0")
        if r["policy"] == "bvi" and r["config"] == "C3" and r["seed"] == 0
    ]
    append_rows(folder, "pbvi/Swimmer-v0", extra)
    text = write_report(folder).read_text(encoding="utf-8")
    assert "Left out here" in text and "Swimmer-v0 bvi C3 with `epochs=10` (1 seed)" in text
    assert "1e+06" not in text and "1000000" not in text


def test_certificates_with_their_own_protocol_keep_every_protocol_and_compute_tightness(board_rows):
    from pbvi_bench.report.certificates import certificate_protocols_section

    nominal_dnn = board_rows[(board_rows["policy"] == "dnn") & (board_rows["env"] == board_rows["task"])]
    perturbed = nominal_dnn.assign(
        protocol_hash="pert00000000",
        overrides="",
        protocol="train[config];episodes=10;envs=4;posterior_samples=100;delta=0.05;loss=sigma[0.1773:0.4357]z1",
        perturbed_bound=0.6,
        perturbed_risk_val=[0.2, 0.3, 0.4] * (len(nominal_dnn) // 3),
        perturbed_kl=500.0,
        perturbed_return_mean=100.0,
        perturbed_bound_holds=True,
    )
    # the same policy under another protocol with more seeds would win `one_protocol`; this section keeps both
    frame = pd.concat([board_rows, perturbed], ignore_index=True)
    text = "\n".join(certificate_protocols_section(frame))
    row = table_row(
        text, "Swimmer-v0", "dnn", "default", "pert00000000", "sigma[0.1773:0.4357]z1", "kl", "–", "3"
    )
    header = next(line for line in text.splitlines() if line.startswith("| task |"))
    values = dict(zip(cells(header), cells(row), strict=True))
    tightness = estimate_of([0.6 / 0.2, 0.6 / 0.3, 0.6 / 0.4])
    assert values["perturbed tightness"] == tightness
    assert values["perturbed bound"].startswith("0.6") and values["perturbed holds"] == "3/3"
    assert values["fresh-episode bound"] == "–" and values["episode step"] == "–"
    # fresh-episode certificates under the Bernstein step: the step is named, tightness = bound / risk
    fresh = nominal_dnn.assign(
        protocol_hash="fresh0000000", overrides="",
        protocol="train[config];episodes=100;envs=1;posterior_samples=100;delta=0.05;loss=sigma[0.05:2]z4"
        ";certify_episodes=1000;certify_step=bernstein;certify_sha256=0123456789ab",
        certify_episodes=1000, certify_risk=[0.1, 0.2, 0.4] * (len(nominal_dnn) // 3), certify_bound=0.44,
    )  # fmt: skip
    text = "\n".join(certificate_protocols_section(pd.concat([board_rows, fresh], ignore_index=True)))
    row = table_row(
        text, "Swimmer-v0", "dnn", "default", "fresh0000000", "sigma[0.05:2]z4", "kl", "bernstein"
    )
    values = dict(zip(cells(header), cells(row), strict=True))
    assert values["fresh-episode tightness"] == estimate_of([0.44 / 0.1, 0.44 / 0.2, 0.44 / 0.4])
    # the fixture's valid C3 certificates are listed; its invalid C1 and C2 ones are not
    listed = "\n".join(certificate_protocols_section(board_rows))
    assert "| Swimmer-v0 | bvi | C3 |" in listed and "| Swimmer-v0 | bvi | C1 |" not in listed
    none = board_rows.assign(cert_valid=False)
    assert "No run has a valid" in "\n".join(certificate_protocols_section(none))


def estimate_of(values: list[float]) -> str:
    low, high = bootstrap_ci(np.array(values), seed=report.BOOTSTRAP_SEED)
    return format_estimate(Estimate(float(np.mean(values)), low, high, len(values), len(values)))


def _swimmer_dnn(board_rows: pd.DataFrame) -> pd.DataFrame:
    nominal = board_rows["env"] == board_rows["task"]
    return board_rows[nominal & (board_rows["policy"] == "dnn") & (board_rows["task"] == "pbvi/Swimmer-v0")]


def _pbb_rows(board_rows: pd.DataFrame, bound: list[float], returns: list[float], holds=True) -> pd.DataFrame:
    """The fixture's nominal Swimmer dnn rows relabelled as pbb f-quad, held-out risk 0.2, one value per seed."""
    return _swimmer_dnn(board_rows).assign(
        policy="pbb", config="f-quad", config_hash="pbb000000000", cert_bound=bound, cert_risk_val=0.2,
        return_mean=returns, cert_valid=True, cert_bound_holds=holds,
    )  # fmt: skip


def test_pbb_targets_are_checked_per_seed_against_dnn(board_rows):
    from pbvi_bench.report.certificates import pbb_targets_section
    from pbvi_bench.report.text import format_number
    from pbvi_bench.stats import ratio_ci

    dnn = _swimmer_dnn(board_rows)
    assert len(dnn) == 3
    dnn_mean = float(dnn["return_mean"].mean())

    def verdict(bound, returns, holds=True) -> dict[str, str]:
        frame = pd.concat([board_rows, _pbb_rows(board_rows, bound, returns, holds)], ignore_index=True)
        text = "\n".join(pbb_targets_section(frame))
        header = next(line for line in text.splitlines() if line.startswith("| task |"))
        return dict(zip(cells(header), cells(table_row(text, "Swimmer-v0", "f-quad")), strict=True))

    good = [dnn_mean * 0.95] * 3
    met = verdict([0.24, 0.25, 0.23], good)  # tightness 1.2, 1.25, 1.15
    assert met["targets"] == "met" and met["seeds ≤ 1.25×"] == "3/3" and met["worst tightness"] == "1.25"
    low_share, high_share = ratio_ci(good, dnn.sort_values("seed")["return_mean"].to_numpy(), seed=0)
    assert low_share < 0.95 < high_share  # dnn's seeds differ: the ratio has an interval
    expected = f"0.95 [{format_number(low_share)}, {format_number(high_share)}]"
    assert met["return / dnn"] == expected and met["valid and holds"] == "3/3"
    one_loose = verdict([0.24, 0.2502, 0.23], good)  # one seed at 1.251: the worst seed decides
    assert one_loose["targets"] == "missed: tightness" and one_loose["seeds ≤ 1.25×"] == "2/3"
    low = verdict([0.24, 0.24, 0.24], [dnn_mean * 0.89] * 3)
    assert low["targets"] == "missed: return"
    failed = verdict([0.24, 0.24, 0.24], good, holds=[True, False, True])
    assert failed["targets"] == "missed: holds" and failed["valid and holds"] == "2/3"
    assert met["return / dnn, all seeds"] == "–"  # no seed beyond the judged ones
    assert "No pbb rows." in pbb_targets_section(board_rows)
    # rows whose protocol names no candidate file are not pre-registered; those under one are
    assert met["pre-registered"] == "no"
    registered = _pbb_rows(board_rows, [0.24] * 3, good)
    registered["protocol"] = registered["protocol"] + ";candidates=75cf4f1f1bf6"
    text = "\n".join(pbb_targets_section(pd.concat([board_rows, registered], ignore_index=True)))
    header = next(line for line in text.splitlines() if line.startswith("| task |"))
    values = dict(zip(cells(header), cells(table_row(text, "Swimmer-v0", "f-quad")), strict=True))
    assert values["pre-registered"] == "yes" and "does not hold as stated" in text


def test_pbb_targets_are_judged_on_the_lowest_five_seeds_of_pbb_and_of_dnn(board_rows):
    """Seeds added later (here a sixth, where dnn's is poor) are shown beside the verdict, never in it."""
    from pbvi_bench.report.certificates import PBB_TARGET_SEEDS, pbb_targets_section
    from pbvi_bench.report.text import format_number

    assert PBB_TARGET_SEEDS == 5
    dnn = _swimmer_dnn(board_rows)
    later = dnn.assign(seed=dnn["seed"] + 3, run_id=dnn["run_id"] + "-later")
    later.loc[later["seed"] == later["seed"].max(), "return_mean"] = 1.0
    with_later = pd.concat([board_rows, later], ignore_index=True)
    dnn_returns = _swimmer_dnn(with_later).sort_values("seed")["return_mean"].to_numpy()
    assert len(dnn_returns) == 6
    returns = [0.89 * float(dnn_returns[:5].mean())] * 6  # 0.89 of dnn's on seeds 0-4, ~1.07 on all six
    frame = pd.concat([with_later, _pbb_rows(with_later, [0.24] * 6, returns)], ignore_index=True)
    text = "\n".join(pbb_targets_section(frame))
    header = next(line for line in text.splitlines() if line.startswith("| task |"))
    values = dict(zip(cells(header), cells(table_row(text, "Swimmer-v0", "f-quad")), strict=True))
    assert values["targets"] == "missed: return" and values["seeds"] == "5"
    assert values["return / dnn"].startswith("0.89 [") and values["valid and holds"] == "5/5"
    every = format_number(returns[0] / float(dnn_returns.mean()))
    assert every.startswith("1.0") and values["return / dnn, all seeds"].startswith(every + " [")
    assert values["return / dnn, all seeds"].endswith("(6 and 6 seeds)")


def test_the_demos_figure_plots_the_retained_fraction_per_number_of_demonstrations(tmp_path):
    from pbvi_bench.report import figures

    records = []
    for demos, kept in ((0, 0.5), (1, 0.1)):
        protocol = "train[config];episodes=100;actions=deterministic" + (f";demos={demos}" if demos else "")
        for env, share in (("pbvi/HalfCheetah-v0", 1.0), ("pbvi/HalfCheetahLight-v0", kept)):
            for seed in range(3):
                values = [share * (4000.0 + 10 * seed + episode) for episode in range(100)]
                records.append({"task": "pbvi/HalfCheetah-v0", "env": env, "policy": "dnn", "config": "default",
                                "seed": seed, "episodes": 100, "protocol": protocol, "protocol_hash": f"p{demos}", "overrides": "",
                                "returns": ";".join(map(repr, values)), "return_mean": float(np.mean(values))})  # fmt: skip
    frame = pd.DataFrame(records)
    lines = figures.demos_figure(frame, tmp_path / "demos.png")
    assert "![Retained fraction against the number of demonstrations per policy](demos.png)" in lines
    assert (tmp_path / "demos.png").exists()
    assert figures._demos_of(frame).tolist()[:3] == [10, 10, 10]  # the reference rows train on all 10
    # the figure's points as a table: 50% kept on all 10 demonstrations, 10% on 1, none on 2 or 5
    table = "\n".join(lines)
    header = next(line for line in table.splitlines() if line.startswith("| modified env |"))
    values = dict(
        zip(cells(header), cells(table_row(table, "HalfCheetahLight-v0", "dnn default")), strict=True)
    )
    assert values["10 episodes (all)"] == "50% [50%, 50%] (3 × 100)"
    assert values["1 episode"] == "10% [10%, 10%] (3 × 100)"
    assert values["2 episodes"] == values["5 episodes"] == "–"
    only_reference = frame[frame["protocol_hash"] == "p0"]
    assert "figure omitted" in figures.demos_figure(only_reference, tmp_path / "none.png")[-1]
    # a 1-demonstration fit under an override is another protocol: it is no point of the figure
    overridden = frame.assign(overrides=np.where(frame["protocol_hash"] == "p1", "epochs=300", ""))
    assert "figure omitted" in figures.demos_figure(overridden, tmp_path / "overridden.png")[-1]


def test_one_protocol_keeps_the_shifts_grid_over_a_nominal_only_grid():
    from pbvi_bench.report import frames

    def rows(protocol_hash: str, envs: list[str], seeds: int, episodes: int = 100) -> pd.DataFrame:
        return pd.DataFrame(
            [
                {"task": "pbvi/Swimmer-v0", "policy": "dnn", "config": "default", "config_hash": "c" * 12,
                 "protocol_hash": protocol_hash, "protocol": f"train[config];episodes={episodes}",
                 "episodes": episodes, "overrides": "", "seed": seed, "env": env}
                for seed in range(seeds) for env in envs
            ]
        )  # fmt: skip

    shifts = ["pbvi/Swimmer-v0", "pbvi/SwimmerHeavy-v0", "pbvi/SwimmerLongTorso-v0"]
    # the fresh-episode grid's "0…" hash sorts first: only the envs criterion keeps the shifts' grid
    grid, nominal_only = rows("f" * 12, shifts, 5), rows("0" * 12, shifts[:1], 5)
    kept, left_out = frames.one_protocol(pd.concat([nominal_only, grid], ignore_index=True))
    assert set(kept["protocol_hash"]) == {"f" * 12} and len(left_out) == 1
    # more seeds still win among protocols that score the paper's shift
    more_seeds = rows("0" * 12, shifts, 6)
    kept, _ = frames.one_protocol(pd.concat([grid, more_seeds], ignore_index=True))
    assert set(kept["protocol_hash"]) == {"0" * 12}
    ten = rows("0" * 12, shifts, 6, episodes=10)
    kept, _ = frames.one_protocol(pd.concat([grid, ten], ignore_index=True))
    assert set(kept["protocol_hash"]) == {"f" * 12}  # the reference episodes before more seeds
    # a nominal-only grid never displaces one that scores the paper's shift, whatever its episodes
    # (mcdropout's 1 x 100 certificate row had taken the place of its 5 x 10 rows)
    nominal_100 = rows("0" * 12, shifts[:1], 1)
    kept, _ = frames.one_protocol(
        pd.concat([rows("f" * 12, shifts, 5, episodes=10), nominal_100], ignore_index=True)
    )
    assert set(kept["protocol_hash"]) == {"f" * 12}


def test_the_first_screen_gives_the_headline_certificate_and_whether_it_meets_its_target():
    from pbvi_bench.report.summary import certificate_line, certificate_table

    def row(
        policy,
        seed,
        risk,
        bound,
        step=";certify_step=bernstein",
        env="pbvi/Swimmer-v0",
        overrides="",
        task="pbvi/Swimmer-v0",
        config="default",
    ):
        return {"task": task, "env": env, "policy": policy, "config": config, "seed": seed,
                "overrides": overrides, "protocol": f"train[config];certify_episodes=1000{step}",
                "certify_episodes": 1000, "certify_risk": risk, "certify_bound": bound}  # fmt: skip

    rows = [row("dnn", 0, 0.2, 0.21), row("dnn", 1, 0.2, 0.22), row("ensemble", 0, 0.1, 0.11)]
    ignored = [
        row("dnn", 2, 0.2, 0.4, step=""),  # the kl step: not the headline's
        row("dnn", 3, 0.2, 0.4, env="pbvi/SwimmerHeavy-v0"),  # a shifted env
        row("dnn", 4, 0.2, 0.4, overrides="epochs=10"),  # not the config's own training
    ]
    line = certificate_line(pd.DataFrame(rows + ignored))
    assert line.endswith(
        "on 1000 episodes: the largest of 3 rows 1.1, met; per task and policy in the table below."
    )
    over = certificate_line(pd.DataFrame([*rows, row("mcdropout", 0, 0.1, 0.12)]))
    assert "the largest of 4 rows 1.2, not met" in over
    assert certificate_line(pd.DataFrame(ignored)).endswith(": no rows yet.")
    assert certificate_table(pd.DataFrame(ignored)) == []

    # per task and policy: the mean over seeds, the seeds, the largest; the config where not default
    hopper = row("bvi", 0, 0.1, 0.105, task="pbvi/Hopper-v0", env="pbvi/Hopper-v0", config="C3")
    table = certificate_table(pd.DataFrame([*rows, *ignored, hopper]))
    assert table[-1].splitlines() == [
        "| task | dnn | bvi | ensemble |",
        "|---|---|---|---|",
        "| Hopper-v0 | – | C3 1.05 (1 seed) | – |",
        "| Swimmer-v0 | 1.075 (2 seeds, largest 1.1) | – | 1.1 (1 seed) |",
    ]
    # a row on another bounded loss is its own column, named by its loss, never pooled with the default's
    apart = row("dnn", 0, 0.2, 0.3) | {
        "protocol": "train[config];loss=sigma[0.179:0.4375]z1;certify_episodes=1000;certify_step=bernstein"
    }
    other = certificate_table(pd.DataFrame([*rows, apart]))[-1].splitlines()
    assert other[0] == "| task | dnn | ensemble | dnn (calibrated-apart loss) |"
    assert other[2] == "| Swimmer-v0 | 1.075 (2 seeds, largest 1.1) | 1.1 (1 seed) | 1.5 (1 seed) |"


def test_the_leaderboard_section_ranks_the_nominal_and_the_papers_modified_envs_only(built, board_rows):
    _, text = built
    board = section(text, "## Leaderboard per task")
    shown = {
        line.split(" | ")[0].lstrip("| ")
        for line in board.splitlines()
        if line.startswith("| ") and "---" not in line
    }
    assert shown == {"env", "Swimmer-v0", "SwimmerHeavy-v0", "HalfCheetah-v0", "HalfCheetahLight-v0"}
    for task in ("pbvi/Swimmer-v0", "pbvi/HalfCheetah-v0"):
        rows = board_rows[board_rows["task"] == task]
        ladder = rows.loc[(rows["env"] != task) & ~rows["env"].str.contains("Heavy|Light"), "env"].nunique()
        assert (
            ladder > 0
            and f"The ladders' other {ladder} envs: `pbvi-bench leaderboard --task {task}`." in board
        )
    # the ranks within an env are those of all its rows: the dnn ranks 3rd of 4 on the modified env
    assert cells(table_row(board, "SwimmerHeavy-v0", "dnn", "default"))[6] == "3"


def test_the_figures_draw_the_six_series_and_every_one_of_yours(board_rows, monkeypatch):
    # your folder's rows beside the reference (`report --against`), and a plug-in of your own
    mine = board_rows[board_rows["policy"].isin(["dnn", "bvi"])].assign(
        policy=lambda rows: rows["policy"] + " (mine)"
    )
    plugin = board_rows[board_rows["policy"] == "dnn"].assign(policy="mypkg:Policy")
    rows = pd.concat([board_rows, mine, plugin], ignore_index=True)
    styles = figures.series_styles(rows)
    fixed = dict(zip(figures.FIGURE_SERIES, figures.distinct_colors(len(figures.FIGURE_SERIES)), strict=True))
    assert ("bvi", "C1") not in styles  # the reference's other configs are in the tables
    assert styles[("dnn (mine)", "default")] == figures.SeriesStyle(fixed[("dnn", "default")], dashed=True)
    assert styles[("bvi (mine)", "C1")].dashed and styles[("bvi (mine)", "C1")].color not in fixed.values()
    assert styles[("bvi (mine)", "C3")].color == fixed[("bvi", "C3")]
    plugin_style = styles[("mypkg:Policy", "default")]
    assert not plugin_style.dashed and plugin_style.color not in fixed.values()
    assert plugin_style.color != styles[("bvi (mine)", "C1")].color
    assert list(styles)[:2] == [("dnn", "default"), ("bvi", "C3")]  # the six first, in their order

    kept = _drawn(monkeypatch)
    figures.generalization_figure(rows, Path("unused.png"))
    figures.profile_figure(rows, Path("unused.png"))
    generalization, profile = kept
    for fig in (generalization, profile):
        labels = [label for axis in fig.axes for label in _legend(axis)]
        for label in ("dnn (mine) default", "bvi (mine) C1", "mypkg:Policy default", "bvi C3"):
            assert any(text.startswith(label) for text in labels), (label, labels)
    # yours dashed, the reference's solid
    drawn = {line.get_label().rsplit(" (", 1)[0]: line.get_linestyle()
             for axis in profile.axes for line in axis.get_lines()}  # fmt: skip
    assert drawn["dnn (mine) default"] == "--" and drawn["dnn default"] == "-"
    assert drawn["mypkg:Policy default"] == "-"


@pytest.mark.slow
def test_the_committed_report_is_the_one_its_rows_give(tmp_path):
    # a row that the report cannot take (it once raised on one pbb seed beside dnn's ten) fails here
    for csv_path in COMMITTED.glob("*.csv"):
        shutil.copy(csv_path, tmp_path / csv_path.name)
    path = write_report(tmp_path, traces_dir=COMMITTED / "traces")
    assert path.read_text(encoding="utf-8") == (COMMITTED / REPORT_FILE).read_text(encoding="utf-8"), (
        "leaderboard/REPORT.md is not the report of the committed rows: regenerate it with "
        "`pbvi-bench report --leaderboard leaderboard`"
    )


def test_provenance_counts_runs_per_machine_and_those_that_do_not_record_one():
    runs = pd.DataFrame(
        {
            "task": ["pbvi/Swimmer-v0"] * 5,
            "run_id": ["a", "a", "b", "c", "d"],  # run a has two rows: counted once
            "overrides": [""] * 5,
            "pbvi_bench_version": ["0.1.0"] * 5,
            "git_commit": ["abc"] * 5,
            "machine": ["cpu B", "cpu B", "cpu A", np.nan, "cpu B"],
        }
    )
    text = "\n".join(sentences.provenance(runs))
    assert (
        "Machines (the CPU and torch threads of each run; another CPU can round apart): 1 run on `cpu A`; "
        "2 runs on `cpu B`; 1 run made before rows recorded their machine." in text
    )
    assert "Machines" not in "\n".join(sentences.provenance(runs.assign(machine=None)))
