"""`pbvi-bench certify`: `select`, the pre-registered choice among a task's pbb candidates, with every
score; `noise`, what isotropic noise costs a point network and the best certificate it could buy."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pbvi_bench.cli.common import THREADS_HELP, _pin_threads, _print_table, console, fail
from pbvi_bench.errors import PbviError

certify_app = typer.Typer(
    help="Certificates: pbb's pre-registered choice among a task's candidates; a point network's noise trade-off."
)


@certify_app.command("select")
def certify_select(
    task: Annotated[str, typer.Option(help="Nominal task whose training split the candidates certify on.")],
    candidates: Annotated[
        Path | None,
        typer.Option(help="Candidate file (default: the task's committed baselines/candidates/<task>.toml)."),
    ] = None,
    loss: Annotated[
        str,
        typer.Option(
            help="The run's bounded loss: default | expert-calibrated | calibrated-apart (its candidates are eligible)."
        ),
    ] = "default",
    monte_carlo: Annotated[
        str, typer.Option(help="The run's Monte-Carlo step: kl | bernstein (its candidates are eligible).")
    ] = "kl",
    quick: Annotated[
        bool, typer.Option(help="Train the priors with --quick's epochs, as a --quick run.")
    ] = False,
    out: Annotated[
        Path, typer.Option(help="Run artefacts folder: the choice is kept in <out>/selections/ for the runs.")
    ] = Path("runs"),
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Choose among a task's pbb candidates by the pre-registered rule, printing every candidate's score.

    Each eligible candidate's prior is trained on its prior split's training episodes and scored
    on its held-out prior episodes (the certificate split and the validation split are never
    read); the lowest score wins, ties go to the first in the file. A pbb run's certificate is
    valid only when its config is this choice.
    """
    from pbvi_bench import datasets
    from pbvi_bench.bounded_loss import loss_by_name
    from pbvi_bench.checks import check_choice
    from pbvi_bench.harness.registration import changed_reason, rule_choice
    from pbvi_bench.policies.pbb_candidates import candidates_path, read_candidates
    from pbvi_bench.tasks import get_task

    try:
        _pin_threads(threads)
        if get_task(task).role != "nominal":
            raise PbviError(
                f"pbb trains on a nominal task, got {task!r}; its nominal task is {get_task(task).nominal!r}"
            )
        bounded = loss_by_name(loss)
        check_choice("--monte-carlo", monte_carlo, ("kl", "bernstein"))
        path = candidates or candidates_path(task)
        if candidates is None and not path.is_file():
            raise PbviError(f"{task} has no committed candidate file ({path}); name one with --candidates")
        registered = read_candidates(path, task)
        train = datasets.load(task, "train")
        selection = rule_choice(
            registered, train, bounded, monte_carlo, quick=quick, demos=0, out_dir=out, progress=True
        )
    except PbviError as error:
        raise fail(error) from None
    rows = []
    best = selection.scores[selection.chosen].score
    for score in selection.scores:
        candidate = registered.candidates[score.index]
        rows.append([
            str(score.index), candidate.label(), candidate.loss, candidate.monte_carlo,
            "-" if score.holdout_risk is None else f"{score.holdout_risk:.5f}",
            "-" if score.certified_steps is None else str(score.certified_steps),
            "-" if score.score is None else f"{score.score:.5f}",
            "chosen" if score.index == selection.chosen else "tied: the first listed wins" if score.score == best
            else score.note,
        ])  # fmt: skip
    _print_table(
        f"pbb candidates on {task} ({registered.path.name})",
        ["#", "candidate", "loss", "step", "held-out risk", "n", "score", ""],
        rows,
        numeric=["#", "held-out risk", "n", "score"],
    )
    chosen = registered.candidates[selection.chosen]
    lines = [
        f"K = {registered.num_candidates} candidates in {registered.path} (sha256 {registered.short_sha256}): "
        f"every certificate under it pays ln K = {registered.union_kl:.4f}",
        f"chosen: candidates[{selection.chosen}] {chosen.label()}",
        "run it: pbvi-bench run " + " ".join(chosen.run_arguments(task)) + (" --quick" if quick else ""),
    ]
    changed = changed_reason(task, registered)
    if changed:
        lines.append(f"warning: {changed}; rows under this file have cert_valid = false")
    for line in lines:
        console.print(line, highlight=False, markup=False, soft_wrap=True)


@certify_app.command("noise")
def certify_noise(
    task: Annotated[str, typer.Option(help="Nominal task the learner trains on.")],
    policy: Annotated[str, typer.Option(help="A point-network learner: dnn, mcdropout, ensemble.")] = "dnn",
    config: Annotated[str | None, typer.Option(help="Its named config or TOML of overrides.")] = None,
    seed: Annotated[int, typer.Option(help="Training seed (the policy's and its prior's).")] = 0,
    episodes: Annotated[int, typer.Option(help="Rollouts per noise level.")] = 10,
    networks: Annotated[
        int, typer.Option(help="Networks drawn per level for the certified risk (a quarter for validation).")
    ] = 200,
    quick: Annotated[bool, typer.Option(help="Train with --quick's epochs.")] = False,
    threads: Annotated[int, typer.Option(help=THREADS_HELP)] = 1,
) -> None:
    """Why a trained network's perturbed-network certificate is vacuous, or not: for each noise level s,
    the perturbed policy's return and risks, and the certificate at the least KL any prior std gives.

    The learner and its prior are fitted as a `--perturbed-certificate` run fits them (the whole
    training split; its first half). That least KL chooses σ_P with the policy's weights, so its
    bound is no certificate: it is a floor under every σ_P grid's certificate at that s.
    """
    from pbvi_bench import datasets
    from pbvi_bench.harness.perturbed import noise_tradeoff
    from pbvi_bench.harness.runner import fit_with_prior
    from pbvi_bench.harness.spec import RunSpec

    try:
        _pin_threads(threads)
        spec = RunSpec(
            task_id=task, policy=policy, config=config, seeds=(seed,), episodes=episodes,
            leaderboard_dir=None, quick=quick, progress=False, perturbed_certificate=networks,
        )  # fmt: skip
        validation = datasets.load(task, "validation")
        fitted, prior, certified = fit_with_prior(spec, seed)
        tradeoff = noise_tradeoff(
            fitted.point_networks(), prior.point_networks(), certified, validation, task, spec
        )
    except PbviError as error:
        raise fail(error) from None
    columns = [
        "s",
        "return",
        "kept",
        "risk (certified)",
        "risk (validation)",
        "best σ_P",
        "least KL",
        "bound",
        "bound / risk",
    ]
    rows = [
        [f"{level.noise:g}", f"{level.return_mean:.1f}", f"{level.return_mean / tradeoff.unperturbed_return:.0%}" if tradeoff.unperturbed_return else "-",
         f"{level.risk_certified:.4f}", f"{level.risk_validation:.4f}", f"{level.prior_std:.4g}",
         f"{level.kl:.1f}", f"{level.bound:.4f}", f"{level.bound / level.risk_validation:.2f}"]
        for level in tradeoff.levels
    ]  # fmt: skip
    _print_table(
        f"{policy} seed {seed} on {task}: isotropic noise s on every parameter",
        columns,
        rows,
        numeric=columns,
    )
    d = tradeoff.parameters
    console.print(
        f"unperturbed return {tradeoff.unperturbed_return:.1f}; {d} parameters per member; rms distance to "
        f"the prior's weights {(tradeoff.distance / d) ** 0.5:.4g}, rms weight {(tradeoff.weight_norm / d) ** 0.5:.4g}; "
        f"n = {tradeoff.certified_steps} certified steps. The least KL chooses σ_P with the policy's weights: "
        "its bound is a floor under every σ_P grid's certificate at that s, not a certificate.",
        highlight=False, markup=False, soft_wrap=True,
    )  # fmt: skip
