"""`build_site`: the static leaderboard site of a folder of CSVs, written into a folder.

The site opens from `file://` without a server or network: its only script and stylesheet
are the package's `site/assets` files, copied beside the pages, and its figures are SVG files
beside the task pages. Nothing in it depends on the time or the machine, so the same CSVs give
byte-identical files.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pbvi_bench.errors import PbviError
from pbvi_bench.site import figures, front, pages
from pbvi_bench.site.html import GENERATOR
from pbvi_bench.site.methods import REFERENCE_PREFIX, Method, method_rows, methods, read_rows
from pbvi_bench.stats import natural_key

__all__ = ["ASSETS", "SiteResult", "build_site"]

ASSETS = ("site.css", "site.js")
"""The package's asset files, copied to the site's root."""

_WRITTEN = ("index.html", *ASSETS, "tasks", "methods")
"""What a build writes at the site's root (and replaces on a rebuild)."""


@dataclass(frozen=True)
class SiteResult:
    """What `build_site` wrote.

    Attributes:
        folder: the site's root folder.
        pages: the HTML pages, relative to `folder`, sorted.
        figures: the SVG figures, relative to `folder`, sorted.
        methods: the methods shown, in display order.
    """

    folder: Path
    pages: tuple[str, ...]
    figures: tuple[str, ...]
    methods: tuple[Method, ...]


def _check_folder(folder: Path, what: str) -> None:
    if not folder.is_dir():
        state = "is not a folder" if folder.exists() else "does not exist"
        raise PbviError(f"{what} {str(folder)!r} {state} (expected a folder of <Task>-v<N>.csv files)")


def _prepare_out(out: Path) -> None:
    """Refuse a file or a foreign non-empty folder; clear what an earlier build wrote there."""
    if out.exists() and not out.is_dir():
        raise PbviError(f"--out {str(out)!r} is an existing file; name a folder for the site")
    if out.is_dir() and any(out.iterdir()):
        index = out / "index.html"
        if not index.is_file() or f'content="{GENERATOR}"' not in index.read_text(
            encoding="utf-8", errors="replace"
        ):
            raise PbviError(
                f"--out {str(out)!r} is a folder that holds files but no site built here; name an empty or new folder"
            )
        for name in _WRITTEN:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)


def build_site(leaderboard: str | Path, out: str | Path, *, against: str | Path | None = None) -> SiteResult:
    """Write the static site of a reference leaderboard folder (and a user's rows beside it) into `out`.

    Pages: the front page (the paper's claims with their verdicts on the reference rows, links
    to the tasks), one page per task (the leaderboard table, its figures) and one per method
    (per-seed rows, per-episode returns, provenance, the command that reproduces it).

    Args:
        leaderboard: the reference folder, e.g. the committed `leaderboard`.
        out: the site's folder: new, empty, or a site built before (its pages are replaced).
        against: a folder of your rows, shown beside the reference and marked as yours.

    Returns:
        What was written.

    Raises:
        PbviError: a missing leaderboard folder, an `out` that is a file or a folder of other
            files, a malformed leaderboard file, or no rows.
    """
    reference, out = Path(leaderboard), Path(out)
    _check_folder(reference, "leaderboard folder")
    if against is not None:
        _check_folder(Path(against), "--against folder")
    frame = read_rows(reference, None if against is None else Path(against))
    claims = front.claim_lines(reference)
    shown = methods(frame)
    _prepare_out(out)

    written, drawn = ["index.html"], []
    tasks = sorted(set(frame["task"]), key=natural_key)
    summary = []
    for task in tasks:
        rows = frame[frame["task"] == task]
        mine = [m for m in shown if m.task == task]
        summary.append((task, len(mine), len(rows)))
        files = {}
        for name, draw, file in (
            ("generalization", figures.generalization_svg, pages.generalization_file(task)),
            ("certificate", figures.certificate_svg, pages.certificate_file(task)),
        ):
            path = out / "tasks" / file
            path.parent.mkdir(parents=True, exist_ok=True)
            files[name] = file if draw(rows, task, path) else None
            if files[name] is not None:
                drawn.append(f"tasks/{file}")
        _write(out / pages.task_path(task), pages.task_page(task, mine, **files))
        written.append(pages.task_path(task))
        for method in mine:
            _write(out / pages.method_path(method), pages.method_page(method, method_rows(rows, method)))
            written.append(pages.method_path(method))
    sources = sorted(set(frame["source"]), key=lambda s: (not s.startswith(REFERENCE_PREFIX), s))
    _write(out / "index.html", pages.front_page(claims, summary, sources))
    for name in ASSETS:
        (out / name).write_bytes(resources.files("pbvi_bench.site").joinpath("assets", name).read_bytes())
    return SiteResult(out, tuple(sorted(written)), tuple(sorted(drawn)), tuple(shown))
