"""Small HTML pieces the pages are made of: the page shell, tables with scoped headers, estimate cells.

Every text put into the HTML goes through `html.escape` here (`esc`); attributes are quoted.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from pbvi_bench.report.stats import Estimate
from pbvi_bench.report.text import DASH, format_estimate, format_number

__all__ = ["Cell", "GENERATOR", "esc", "estimate_cell", "number_cell", "page", "table", "text_cell"]

GENERATOR = "pbvi-bench site"
"""The `generator` meta of every page; a folder whose `index.html` has it may be rebuilt in place."""


def esc(text: object) -> str:
    """Text escaped for HTML content and quoted attributes."""
    return html.escape(str(text), quote=True)


@dataclass(frozen=True)
class Cell:
    """One table cell.

    Attributes:
        text: what it shows (escaped when rendered).
        sort: the value the sorter orders by (a number as `repr`, or text); None: the text.
        href: a link the text points to.
        data: further `data-*` attributes (e.g. the estimate's interval).
        title: a tooltip.
    """

    text: str
    sort: str | None = None
    href: str | None = None
    data: Mapping[str, str] = field(default_factory=dict)
    title: str | None = None


def text_cell(text: object, *, href: str | None = None, title: str | None = None) -> Cell:
    """A text cell (`–` for an empty value)."""
    shown = DASH if text is None or str(text) == "" else str(text)
    return Cell(shown, sort="" if shown == DASH else shown, href=href, title=title)


def number_cell(value: float | None) -> Cell:
    """A number as the report writes it (the sorter reads the shown number)."""
    if value is None or value != value:
        return Cell(DASH, sort="")
    return Cell(format_number(value))


def estimate_cell(value: Estimate | None) -> Cell:
    """`mean [low, high]` (`report.text.format_estimate`); `data-low`, `data-high` and `data-n` hold the full values."""
    if value is None:
        return Cell(DASH, sort="")
    data = {"low": repr(value.low), "high": repr(value.high), "n": str(value.count)}
    return Cell(format_estimate(value), sort=repr(value.mean), data=data)


def _attributes(values: Mapping[str, str | None]) -> str:
    return "".join(f' {name}="{esc(value)}"' for name, value in values.items() if value is not None)


def _cell(cell: Cell, tag: str, scope: str | None) -> str:
    attributes = {"scope": scope, "data-sort": cell.sort, "title": cell.title}
    attributes.update({f"data-{key}": value for key, value in cell.data.items()})
    content = esc(cell.text)
    if cell.href is not None:
        content = f'<a href="{esc(cell.href)}">{content}</a>'
    return f"<{tag}{_attributes(attributes)}>{content}</{tag}>"


def table(
    caption: str,
    columns: Sequence[str],
    rows: Sequence[Sequence[Cell]],
    *,
    table_id: str,
    sortable: bool = False,
    row_data: Sequence[Mapping[str, str]] | None = None,
    row_classes: Sequence[str] | None = None,
) -> str:
    """A `<table>` with a caption, `<th scope="col">` headers and the first cell of each row a `<th scope="row">`.

    Args:
        caption: the table's caption.
        columns: the header texts.
        rows: one sequence of cells per row, as many as `columns`.
        table_id: the table's `id` (filters name it).
        sortable: give each header a button that sorts the rows by its column (`site.js`).
        row_data: per row, `data-*` attributes (what the filters match).
        row_classes: per row, a class (e.g. `yours`).
    """
    if sortable:
        header = "".join(
            f'<th scope="col" aria-sort="none"><button type="button">{esc(c)}</button></th>' for c in columns
        )
    else:
        header = "".join(f'<th scope="col">{esc(c)}</th>' for c in columns)
    body = []
    for index, cells in enumerate(rows):
        attributes: dict[str, str | None] = {"class": row_classes[index] if row_classes else None}
        if row_data is not None:
            attributes.update({f"data-{key}": value for key, value in row_data[index].items()})
        first, *rest = cells
        body.append(
            f"<tr{_attributes(attributes)}>{_cell(first, 'th', 'row')}"
            + "".join(_cell(c, "td", None) for c in rest)
            + "</tr>"
        )
    classes = "sortable" if sortable else "plain"
    return "\n".join(
        [
            '<div class="scroll">',
            f'<table id="{esc(table_id)}" class="{classes}">',
            f"<caption>{esc(caption)}</caption>",
            f"<thead><tr>{header}</tr></thead>",
            "<tbody>",
            *body,
            "</tbody>",
            "</table>",
            "</div>",
        ]
    )


def page(title: str, body: str, *, root: str) -> str:
    """A complete page: viewport meta, the shipped stylesheet and script (relative links), no remote resource.

    Args:
        title: the page's title and heading (escaped).
        body: the page's HTML below the heading.
        root: the relative path from the page to the site's root folder (`""` or `"../../"`).
    """
    return "\n".join(
        [
            "<!DOCTYPE html>",
            '<html lang="en">',
            "<head>",
            '<meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f'<meta name="generator" content="{GENERATOR}">',
            f"<title>{esc(title)}</title>",
            '<link rel="icon" href="data:,">',
            f'<link rel="stylesheet" href="{root}site.css">',
            f'<script src="{root}site.js" defer></script>',
            "</head>",
            "<body>",
            f'<header><nav><a href="{root}index.html">pbvi-bench leaderboard</a></nav></header>',
            "<main>",
            f"<h1>{esc(title)}</h1>",
            body,
            "</main>",
            "</body>",
            "</html>",
            "",
        ]
    )
