"""The site's pages as HTML text: the front page, a page per task, a page per method.

Layout of the site (paths relative to its root): `index.html`; `tasks/<Task>.html` with its
figures `tasks/<Task>-generalization.svg` and `tasks/<Task>-certificate.svg`;
`methods/<Task>/<slug>.html`; `site.css` and `site.js`.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from pbvi_bench.report.figures import FIGURE_SERIES
from pbvi_bench.report.text import DASH, count, format_number, short
from pbvi_bench.site.front import ClaimLine
from pbvi_bench.site.html import Cell, esc, estimate_cell, number_cell, page, table, text_cell
from pbvi_bench.site.methods import REFERENCE_PREFIX, Method
from pbvi_bench.site.reproduce import reproduce_command

__all__ = [
    "LEADERBOARD_COLUMNS",
    "PROVENANCE_COLUMNS",
    "certificate_file",
    "front_page",
    "generalization_file",
    "method_page",
    "method_path",
    "task_page",
    "task_path",
]

LEADERBOARD_COLUMNS = (
    "policy", "config", "rows", "protocol", "seeds", "nominal return", "shifted return", "retained fraction",
    "NLL", "certificate", "held-out risk",
)  # fmt: skip
"""The task table's columns, in order."""

PROVENANCE_COLUMNS = (
    "git_commit", "pbvi_bench_version", "gymnasium_version", "mujoco_version", "torch_version", "machine",
    "dataset_sha256", "certify_sha256", "config_hash", "policy_hash", "protocol_hash", "run_id",
)  # fmt: skip
"""The row columns a method page lists as its provenance."""

_SEED_COLUMNS = (
    ("seed", "seed"), ("env", "env"), ("return", "return_mean"), ("return std", "return_std"),
    ("episodes", "episodes"), ("failed", "failed_episodes"), ("normalized score", "normalized_score"),
    ("NLL", "nll_gibbs"), ("certificate", "cert_bound"), ("held-out risk", "cert_risk_val"),
)  # fmt: skip


def task_path(task: str) -> str:
    """A task page's path from the site's root."""
    return f"tasks/{short(task)}.html"


def generalization_file(task: str) -> str:
    """The file name of a task's return-against-shift figure (beside its page)."""
    return f"{short(task)}-generalization.svg"


def certificate_file(task: str) -> str:
    """The file name of a task's certificate figure (beside its page)."""
    return f"{short(task)}-certificate.svg"


def method_path(method: Method) -> str:
    """A method page's path from the site's root."""
    return f"methods/{short(method.task)}/{method.slug}.html"


def _source_label(source: str) -> str:
    return "reference" if source.startswith(REFERENCE_PREFIX) else "yours"


def _folder(source: str) -> str:
    return source.removeprefix(REFERENCE_PREFIX)


# ---------------------------------------------------------------------------------------------
# Front page


def front_page(
    claims: Sequence[ClaimLine], tasks: Sequence[tuple[str, int, int]], sources: Sequence[str]
) -> str:
    """The front page: each claim with its verdict on one line, then a link to each task page.

    Args:
        claims: the claims checked on the reference rows (`front.claim_lines`).
        tasks: (task, methods, rows) per task, in display order.
        sources: the rows' sources (the reference first).
    """
    items = []
    for line in claims:
        where = esc(line.where)
        if line.task is not None and any(task == line.task for task, _, _ in tasks):
            where = f'<a href="{esc(task_path(line.task))}">{where}</a>'
        verdict_class = "verdict-" + line.verdict.replace(" ", "-")
        items.append(
            f'<li><span class="verdict {verdict_class}">{esc(line.verdict)}</span> '
            f"Table {line.table} · {esc(line.claim)} · {where}"
            f' <span class="evidence">({esc(line.evidence)})</span></li>'
        )
    task_items = [
        f'<li><a href="{esc(task_path(task))}">{esc(short(task))}</a>: '
        f"{esc(count(methods, 'method'))}, {esc(count(rows, 'row'))}</li>"
        for task, methods, rows in tasks
    ]
    folders = ", ".join(f"{_folder(s)} ({_source_label(s)})" for s in sources)
    body = [
        f"<p>Built from the leaderboard CSVs in {esc(folders)}. Numbers are the mean across seeds with its "
        "95% percentile-bootstrap interval, <code>mean [low, high]</code>, as <code>pbvi-bench leaderboard</code> "
        "and <code>REPORT.md</code> compute them.</p>",
        "<h2>The paper's claims</h2>",
        "<p>Checked on the reference rows, per (task, policy, config) the reference protocol where it has "
        "rows, else the one with the most seeds (the report's rule).</p>",
        '<ul class="claims">',
        *items,
        "</ul>",
        "<h2>Tasks</h2>",
        '<ul class="tasks">',
        *task_items,
        "</ul>",
    ]
    return page("pbvi-bench leaderboard", "\n".join(body), root="")


# ---------------------------------------------------------------------------------------------
# Task page


def _leaderboard_row(method: Method) -> list[Cell]:
    link = f"../{method_path(method)}"
    return [
        text_cell(method.policy, href=link),
        text_cell(method.config),
        text_cell(_source_label(method.source)),
        text_cell(method.protocol_hash, title=method.protocol),
        Cell(str(len(method.seeds)), sort=str(len(method.seeds))),
        estimate_cell(method.nominal_return),
        estimate_cell(method.shifted_return),
        estimate_cell(method.retained),
        estimate_cell(method.nll),
        estimate_cell(method.certificate),
        estimate_cell(method.heldout_risk),
    ]


def _filter(name: str, label: str, values: Sequence[tuple[str, str]], table_id: str) -> str:
    options = '<option value="">all</option>' + "".join(
        f'<option value="{esc(value)}">{esc(text)}</option>' for value, text in values
    )
    return (
        f'<label>{esc(label)} <select data-filter="{esc(name)}" data-table="{esc(table_id)}">'
        f"{options}</select></label>"
    )


def _figure(file: str | None, alt: str, caption: str, missing: str) -> str:
    if file is None:
        return f"<p>{esc(missing)}</p>"
    return f'<figure><img src="{esc(file)}" alt="{esc(alt)}"><figcaption>{esc(caption)}</figcaption></figure>'


def task_page(
    task: str,
    methods: Sequence[Method],
    *,
    generalization: str | None,
    certificate: str | None,
) -> str:
    """A task's leaderboard: one sortable, filterable row per method, then its figures.

    Args:
        task: the nominal task.
        methods: the task's methods, in display order.
        generalization: the return-against-shift figure's file name, None where there is none.
        certificate: the certificate figure's file name, None where there is none.
    """
    table_id = "leaderboard"
    protocols = sorted({(m.protocol_hash, m.protocol) for m in methods})
    policies = sorted({m.policy for m in methods})
    sources = sorted({_source_label(m.source) for m in methods})
    filters = [
        _filter("protocol", "protocol", [(h, f"{h}: {d}") for h, d in protocols], table_id),
        _filter("policy", "policy", [(p, p) for p in policies], table_id),
    ]
    if len(sources) > 1:
        filters.append(_filter("rows", "rows", [(s, s) for s in sources], table_id))
    rows = [_leaderboard_row(m) for m in methods]
    row_data = [
        {
            "protocol": m.protocol_hash,
            "policy": m.policy,
            "rows": _source_label(m.source),
            "config": m.config,
            "config-hash": m.config_hash,
            "method": m.slug,
        }
        for m in methods
    ]
    classes = ["reference" if m.reference else "yours" for m in methods]
    envs = sorted({env for m in methods for env in m.envs if env != task})
    body = [
        '<p><a href="../index.html">All tasks</a></p>',
        f"<p>Rows on the nominal env {esc(short(task))} and {esc(count(len(envs), 'shifted env'))}. "
        "Each row is one method: a policy and config under one protocol (hover the protocol's hash for its "
        "description). Returns are undiscounted episode sums; <em>shifted return</em> is the mean over the "
        "method's shifted envs (one value per seed), <em>retained fraction</em> the shifted over the nominal "
        "return (the two resampled independently); NLL is the validation Gibbs NLL on the nominal env (nats per "
        "step), certificate and held-out risk the certified bound and the held-out bounded risk there. "
        "Each cell is the mean across seeds with its 95% bootstrap interval. Click a header to sort.</p>",
        '<div class="filters">',
        *filters,
        f'<p class="shown" aria-live="polite" data-for="{table_id}"></p>',
        "</div>",
        table(
            f"{short(task)}: {count(len(methods), 'method')}",
            LEADERBOARD_COLUMNS,
            rows,
            table_id=table_id,
            sortable=True,
            row_data=row_data,
            row_classes=classes,
        ),
        "<h2>Figures</h2>",
        _figure(
            generalization,
            f"{short(task)}: the return of the report's six series and of each of yours (mean and 95% interval "
            "across seeds) plotted against the shift's value, one panel per shift axis, the nominal body at 1.",
            "Return against the shift's value (nominal = 1, dotted): the report's six series ("
            + ", ".join(f"{policy} {config}" for policy, config in FIGURE_SERIES)
            + "; the other configs are in the table above) and each of yours, "
            "dashed, each with the protocol the report keeps; hollow markers: the paper's modified tasks; stars "
            "and crosses: the paper's own returns.",
            "No row of these series on a shifted env with a known shift axis: no generalization figure.",
        ),
        _figure(
            certificate,
            f"{short(task)}: the certified bound of each row plotted against its held-out bounded risk, with the "
            "line y = x; points above it have a bound above the risk.",
            "Certified bound against held-out risk, a point per row (filled: nominal env, hollow: a shifted "
            "env, outside the certificate's assumption); above y = x the bound lies above the risk.",
            "No row has both a certified bound and a held-out risk: no certificate figure.",
        ),
    ]
    return page(f"{short(task)} leaderboard", "\n".join(body), root="../")


# ---------------------------------------------------------------------------------------------
# Method page


def _value(row: pd.Series, column: str) -> Cell:
    value = row[column]
    if column in ("seed", "episodes", "failed_episodes"):
        return text_cell(None) if pd.isna(value) else Cell(str(int(value)), sort=str(int(value)))
    if column == "env":
        return text_cell(short(str(value)))
    return number_cell(None if pd.isna(value) else float(value))


def _episode_returns(row: pd.Series) -> str:
    text = row["returns"]
    if pd.isna(text) or str(text) == "":
        return DASH
    return ", ".join(format_number(float(v)) for v in str(text).split(";"))


def _provenance(rows: pd.DataFrame) -> list[list[Cell]]:
    records = []
    for column in PROVENANCE_COLUMNS:
        values = rows[column].fillna("").astype(str)
        for value in sorted(set(values)):
            seeds = sorted({int(s) for s in rows.loc[values == value, "seed"]})
            records.append([text_cell(column), text_cell(value), text_cell(", ".join(str(s) for s in seeds))])
    return records


def method_page(method: Method, rows: pd.DataFrame) -> str:
    """A method's page: what it is, the command that reproduces it, its return per env, its rows, provenance.

    Args:
        method: the method.
        rows: its rows (`methods.method_rows`).
    """
    env_rows = [
        [
            text_cell(short(env)),
            text_cell(rows.loc[rows["env"] == env, "env_role"].iloc[0]),
            number_cell(float(rows.loc[rows["env"] == env, "shift_value"].iloc[0])),
            estimate_cell(value),
        ]
        for env, value in zip(method.envs, method.env_returns, strict=True)
    ]
    seed_rows = [
        [*(_value(row, column) for _, column in _SEED_COLUMNS), text_cell(_episode_returns(row))]
        for _, row in rows.iterrows()
    ]
    facts = [
        ("task", method.task),
        ("policy", method.policy),
        ("config", method.config),
        ("overrides", method.overrides or DASH),
        ("protocol", method.protocol),
        ("seeds", ", ".join(str(s) for s in method.seeds)),
        ("rows", f"{_source_label(method.source)}: {_folder(method.source)}"),
    ]
    body = [
        f'<p><a href="../../{esc(task_path(method.task))}">{esc(short(method.task))} leaderboard</a></p>',
        "<dl>",
        *(f"<dt>{esc(name)}</dt><dd>{esc(value)}</dd>" for name, value in facts),
        "</dl>",
        "<h2>Reproduce</h2>",
        f"<pre><code>{esc(reproduce_command(method))}</code></pre>",
        table(
            "Return per evaluated env: mean across seeds [95% bootstrap interval]",
            ("env", "role", "shift value", "return"),
            env_rows,
            table_id="envs",
            sortable=True,
        ),
        table(
            "Per-seed rows, one per (seed, env), with each episode's return",
            (*(title for title, _ in _SEED_COLUMNS), "episode returns"),
            seed_rows,
            table_id="rows",
            sortable=True,
        ),
        "<h2>Provenance</h2>",
        table(
            "The rows' provenance columns: each value and the seeds whose rows hold it",
            ("column", "value", "seeds"),
            _provenance(rows),
            table_id="provenance",
        ),
    ]
    title = f"{method.policy} {method.config} on {short(method.task)}"
    if not method.reference:
        title += " (yours)"
    return page(title, "\n".join(body), root="../../")
