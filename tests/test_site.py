"""The leaderboard site: its numbers against the package's, user rows beside the reference, determinism,
bad input, and the pages in a real (headless Chromium) browser."""

from __future__ import annotations

import csv
import io
import math
import shlex
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest
import typer.main
from typer.testing import CliRunner

from pbvi_bench.cli import app
from pbvi_bench.report.stats import estimate, ratio_estimate
from pbvi_bench.site import build_site
from pbvi_bench.site.methods import method_rows, read_rows
from pbvi_bench.site.pages import LEADERBOARD_COLUMNS, method_path, task_path
from pbvi_bench.site.reproduce import reproduce_command

runner = CliRunner()
COMMITTED = Path(__file__).resolve().parents[1] / "leaderboard"
CHROMIUM = Path(shutil.which("chromium") or "/usr/bin/chromium")
CHROMEDRIVER = Path(shutil.which("chromedriver") or "/usr/bin/chromedriver")

# ---------------------------------------------------------------------------------------------
# A small leaderboard from the committed CSVs: all of Hopper (one env, certificates, claims),
# Swimmer's bvi and dnn rows of the reduced grid (eight envs: the generalization figure).


def _copy_rows(source: Path, target: Path, keep) -> int:
    with open(source, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        rows = [row for row in reader if keep(row)]
        header = reader.fieldnames
    with open(target, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=header, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return len(rows)


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("site")
    reference, yours = root / "reference", root / "yours"
    reference.mkdir()
    yours.mkdir()
    shutil.copy(COMMITTED / "Hopper-v0.csv", reference / "Hopper-v0.csv")
    swimmer = pd.read_csv(COMMITTED / "Swimmer-v0.csv", dtype=str)
    reduced = swimmer.loc[swimmer["overrides"] == "epochs=300", "protocol_hash"].iloc[0]
    kept = _copy_rows(
        COMMITTED / "Swimmer-v0.csv",
        reference / "Swimmer-v0.csv",
        lambda row: row["protocol_hash"] == reduced and row["policy"] in ("bvi", "dnn"),
    )
    assert kept > 0
    # your rows: Hopper's dnn rows, as if you had run them yourself
    _copy_rows(COMMITTED / "Hopper-v0.csv", yours / "Hopper-v0.csv", lambda row: row["policy"] == "dnn")
    return {"reference": reference, "yours": yours, "root": root}


@pytest.fixture(scope="module")
def site(folders):
    return build_site(folders["reference"], folders["root"] / "site")


@pytest.fixture(scope="module")
def site_against(folders):
    return build_site(folders["reference"], folders["root"] / "site-against", against=folders["yours"])


class _Tables(HTMLParser):
    """Each `<table>`'s id and body rows: the row's attributes and its cells' attributes and text."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[dict]] = {}
        self._table: str | None = None
        self._row: dict | None = None
        self._cell: dict | None = None
        self._in_body = False

    def handle_starttag(self, tag, attrs):
        attributes = dict(attrs)
        if tag == "table":
            self._table = attributes["id"]
            self.tables[self._table] = []
        elif tag == "tbody":
            self._in_body = True
        elif tag == "tr" and self._in_body:
            self._row = {"attrs": attributes, "cells": []}
        elif tag in ("td", "th") and self._row is not None:
            self._cell = {"attrs": attributes, "text": ""}

    def handle_data(self, data):
        if self._cell is not None:
            self._cell["text"] += data

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row["cells"].append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "tbody":
            self._in_body = False


def _tables(path: Path) -> dict[str, list[dict]]:
    parser = _Tables()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser.tables


def _same(shown: str | None, expected: float) -> bool:
    """A cell's full value (`repr`) against a number (NaN for a missing interval)."""
    value = float(shown) if shown not in (None, "", "nan") else math.nan
    return (math.isnan(value) and math.isnan(expected)) or value == expected


def _cli_aggregate(metric: str, folders: list[str]) -> pd.DataFrame:
    result = runner.invoke(app, ["leaderboard", "--metric", metric, "--format", "csv", *folders])
    assert result.exit_code == 0, result.output
    return pd.read_csv(io.StringIO(result.stdout), dtype={"config_hash": str, "protocol_hash": str})


COLUMN_OF_METRIC = {
    "return_mean": "nominal return",
    "nll_gibbs": "NLL",
    "cert_bound": "certificate",
    "cert_risk_val": "held-out risk",
}


def _check_against_cli(
    page: Path, expected: pd.DataFrame, task: str, column: str, rows: str = "reference"
) -> int:
    """Every row of the task page (of `rows`: reference or yours) whose method the CLI ranks on the nominal
    env shows the CLI's numbers."""
    index = LEADERBOARD_COLUMNS.index(column)
    nominal = expected[expected["env"] == task]
    checked = 0
    for row in _tables(page)["leaderboard"]:
        attrs = row["attrs"]
        if attrs["data-rows"] != rows:
            continue
        match = nominal[
            (nominal["policy"] == attrs["data-policy"])
            & (nominal["config"] == attrs["data-config"])
            & (nominal["config_hash"] == attrs["data-config-hash"])
            & (nominal["protocol_hash"] == attrs["data-protocol"])
        ]
        cell = row["cells"][index]["attrs"]
        if match.empty:
            assert "data-low" not in cell  # the CLI has no value for it: neither has the site
            continue
        (record,) = match.to_dict("records")
        assert _same(cell["data-sort"], record["mean"]), (attrs, column)
        assert _same(cell["data-low"], record["ci_low"]) and _same(cell["data-high"], record["ci_high"])
        checked += 1
    return checked


# ---------------------------------------------------------------------------------------------
# Numbers


def test_site_numbers_equal_the_leaderboard_command(site, folders):
    checked = 0
    for metric, column in COLUMN_OF_METRIC.items():
        expected = _cli_aggregate(metric, ["--leaderboard", str(folders["reference"])])
        for task in sorted(set(expected["task"])):
            checked += _check_against_cli(site.folder / task_path(task), expected, task, column)
    assert checked >= len(site.methods)  # at least every method's nominal return


def test_shifted_return_and_retained_fraction_are_the_reports_estimates(site, folders):
    frame = read_rows(folders["reference"])
    checked = 0
    for method in site.methods:
        rows = method_rows(frame, method)
        shifted, nominal = rows[rows["env"] != method.task], rows[rows["env"] == method.task]
        by_slug = {
            r["attrs"]["data-method"]: r for r in _tables(site.folder / task_path(method.task))["leaderboard"]
        }
        cells = by_slug[method.slug]["cells"]
        for column, value in (
            ("shifted return", estimate(shifted, "return_mean")),
            ("retained fraction", ratio_estimate(shifted, nominal, "return_mean")),
        ):
            cell = cells[LEADERBOARD_COLUMNS.index(column)]
            if value is None:
                assert cell["text"] == "–"
                continue
            assert _same(cell["attrs"]["data-sort"], value.mean)
            assert _same(cell["attrs"]["data-low"], value.low) and _same(
                cell["attrs"]["data-high"], value.high
            )
            checked += 1
    assert checked > 0  # Swimmer's methods have shifted envs


def test_method_page_lists_every_row_and_episode(site, folders):
    frame = read_rows(folders["reference"])
    for method in site.methods:
        rows = method_rows(frame, method)
        table = _tables(site.folder / method_path(method))["rows"]
        assert len(table) == len(rows)
        for shown, (_, row) in zip(table, rows.iterrows(), strict=True):
            assert shown["cells"][0]["text"] == str(int(row["seed"]))
            if isinstance(row["returns"], str):
                assert len(shown["cells"][-1]["text"].split(", ")) == len(row["returns"].split(";"))
        text = (site.folder / method_path(method)).read_text(encoding="utf-8")
        for commit in set(rows["git_commit"].dropna()):
            assert commit in text
        for sha in set(rows["dataset_sha256"].dropna()):
            assert sha in text


def test_reproduce_command_is_built_from_the_rows_and_uses_run_options(site, folders):
    frame = read_rows(folders["reference"])
    run_options = {
        option for param in typer.main.get_command(app).commands["run"].params for option in param.opts
    }
    for method in site.methods:
        rows = method_rows(frame, method)
        words = shlex.split(reproduce_command(method).split("  #")[0])
        assert words[:2] == ["pbvi-bench", "run"]
        flags = [w for w in words[2:] if w.startswith("--")]
        assert set(flags) <= run_options, set(flags) - run_options
        values = dict(zip(words[2::2], words[3::2], strict=False))
        assert values["--task"] == rows["task"].iloc[0] and values["--policy"] == rows["policy"].iloc[0]
        assert values["--seeds"] == ",".join(str(s) for s in sorted(rows["seed"].unique()))
        assert values.get("--config", "default") == rows["config"].iloc[0]
        overrides = rows["overrides"].iloc[0]
        sets = [words[i + 1] for i, w in enumerate(words) if w == "--set"]
        assert sets == (overrides.split(";") if overrides else [])
        assert reproduce_command(method) in (site.folder / method_path(method)).read_text(encoding="utf-8")


def test_front_page_has_every_claim_and_links_every_task(site, folders):
    from pbvi_bench.site.front import claim_lines

    text = (site.folder / "index.html").read_text(encoding="utf-8")
    lines = claim_lines(folders["reference"])
    assert text.count('<li><span class="verdict') == len(lines) > 0
    for line in lines:
        assert f">{line.verdict}</span> Table {line.table}" in text
    for task in {m.task for m in site.methods}:
        assert f'href="{task_path(task)}"' in text


# ---------------------------------------------------------------------------------------------
# Your rows beside the reference


def test_against_rows_appear_beside_the_reference_and_are_marked(site, site_against, folders):
    task = "pbvi/Hopper-v0"
    reference = _tables(site.folder / task_path(task))["leaderboard"]
    both = _tables(site_against.folder / task_path(task))["leaderboard"]
    yours = [r for r in both if r["attrs"]["class"] == "yours"]
    expected = read_rows(folders["yours"])
    assert len(yours) == expected.groupby(["policy", "config", "config_hash", "protocol_hash"]).ngroups > 0
    assert all(r["cells"][LEADERBOARD_COLUMNS.index("rows")]["text"] == "yours" for r in yours)
    assert {r["attrs"]["data-method"] for r in both if r["attrs"]["class"] == "reference"} == {
        r["attrs"]["data-method"] for r in reference
    }
    mine = [m for m in site_against.methods if not m.reference]
    assert mine and all("(yours)" in (site_against.folder / method_path(m)).read_text("utf-8") for m in mine)
    # your numbers are what `pbvi-bench leaderboard` shows for your folder beside the reference
    cli = _cli_aggregate(
        "return_mean", ["--leaderboard", str(folders["yours"]), "--against", str(folders["reference"])]
    )
    cli = cli[cli["source"] == str(folders["yours"])]
    page = site_against.folder / task_path(task)
    assert _check_against_cli(page, cli.drop(columns="source"), task, "nominal return", "yours") >= len(yours)


# ---------------------------------------------------------------------------------------------
# Determinism and bad input


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_building_twice_gives_identical_files(site, folders):
    again = build_site(folders["reference"], folders["root"] / "site-again")
    first, second = _files(site.folder), _files(again.folder)
    assert sorted(first) == sorted(second) and any(name.endswith(".svg") for name in first)
    assert [name for name in first if first[name] != second[name]] == []
    # a rebuild in place replaces the earlier pages
    build_site(folders["reference"], again.folder)
    assert _files(again.folder) == first


def test_site_command_refuses_bad_folders_in_one_line(tmp_path, folders):
    missing = tmp_path / "nowhere"
    result = runner.invoke(app, ["site", "--leaderboard", str(missing), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and str(missing) in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    afile = tmp_path / "site.html"
    afile.write_text("not a folder")
    result = runner.invoke(app, ["site", "--leaderboard", str(folders["reference"]), "--out", str(afile)])
    assert result.exit_code == 2 and str(afile) in result.output and "existing file" in result.output
    assert len(result.output.strip().splitlines()) == 1 and afile.read_text() == "not a folder"
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    result = runner.invoke(app, ["site", "--leaderboard", str(folders["reference"]), "--out", str(foreign)])
    assert result.exit_code == 2 and str(foreign) in result.output and (foreign / "notes.txt").exists()
    result = runner.invoke(
        app,
        [
            "site",
            "--leaderboard",
            str(folders["reference"]),
            "--out",
            str(tmp_path / "o"),
            "--against",
            str(missing),
        ],
    )
    assert result.exit_code == 2 and str(missing) in result.output


def test_site_command_writes_the_site(tmp_path, folders):
    result = runner.invoke(
        app, ["site", "--leaderboard", str(folders["reference"]), "--out", str(tmp_path / "s")]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "s" / "index.html").is_file() and (tmp_path / "s" / "site.js").is_file()


def test_report_also_writes_the_site(tmp_path, folders):
    folder = tmp_path / "board"
    shutil.copytree(folders["reference"], folder)
    result = runner.invoke(app, ["report", "--leaderboard", str(folder)])
    assert result.exit_code == 0, result.output
    assert (folder / "REPORT.md").is_file() and (folder / "site" / "index.html").is_file()
    assert _files(folder / "site") == _files(build_site(folder, tmp_path / "direct").folder)


def test_no_page_refers_to_a_remote_resource(site_against):
    texts = [
        p.read_text(encoding="utf-8")
        for p in site_against.folder.rglob("*")
        if p.suffix in (".html", ".css", ".js")
    ]
    assert len(texts) == len(site_against.pages) + 2
    for text in texts:
        assert "http://" not in text and "https://" not in text and "//cdn" not in text


def test_pages_are_accessible_html(site):
    for page in site.pages:
        text = (site.folder / page).read_text(encoding="utf-8")
        assert '<meta name="viewport" content="width=device-width, initial-scale=1">' in text
        assert '<html lang="en">' in text
        if "<table" in text:
            assert '<th scope="col"' in text and '<th scope="row"' in text
        for image in text.split("<img")[1:]:
            alt = image.split('alt="', 1)[1].split('"', 1)[0]
            assert len(alt) > 20


# ---------------------------------------------------------------------------------------------
# In a real browser


@pytest.fixture(scope="module")
def browser():
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip(
            f"no browser installed ({CHROMIUM} and {CHROMEDRIVER}; apt-get install chromium chromium-driver)"
        )
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1280,1000"):
        options.add_argument(argument)
    options.binary_location = str(CHROMIUM)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    yield driver
    driver.quit()


def _requests(driver) -> list[str]:
    """The URL of every request the page made (the DevTools network log)."""
    import json

    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


def _open(driver, path: Path) -> None:
    driver.get_log("browser")
    driver.get_log("performance")  # drop the entries of the page before
    driver.get(path.resolve().as_uri())


def test_every_page_loads_from_file_without_errors_or_remote_requests(browser, site_against):
    for page in site_against.pages:
        _open(browser, site_against.folder / page)
        errors = [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "WARNING")]
        assert errors == [], (page, errors)
        requests = _requests(browser)
        assert requests and all(url.startswith(("file://", "data:")) for url in requests), (page, requests)
        assert any(url.endswith("/site.css") for url in requests) and any(
            url.endswith("/site.js") for url in requests
        )
        resources = browser.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
        assert all(url.startswith(("file://", "data:")) for url in resources), (page, resources)
        # the stylesheet and the script ran
        assert (
            browser.execute_script("return getComputedStyle(document.querySelector('main')).maxWidth")
            != "none"
        )
        for image in browser.execute_script("return [...document.images].map(i => [i.alt, i.naturalWidth])"):
            assert image[0] and image[1] > 0, (page, image)


def _column_keys(driver, column: int) -> list[str]:
    return driver.execute_script(
        "return [...document.querySelectorAll('#leaderboard tbody tr')].filter(r => !r.hidden)"
        ".map(r => r.cells[arguments[0]].getAttribute('data-sort'))",
        column,
    )


def test_task_table_in_the_browser_holds_the_builders_numbers_and_sorts(browser, site):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    task = "pbvi/Swimmer-v0"
    methods = [m for m in site.methods if m.task == task]
    _open(browser, site.folder / task_path(task))
    shown = browser.execute_script(
        "return [...document.querySelectorAll('#leaderboard tbody tr')].map(r => [r.dataset.method,"
        " [...r.cells].map(c => c.getAttribute('data-sort'))])"
    )
    by_slug = dict(shown)
    assert sorted(by_slug) == sorted(m.slug for m in methods)
    for method in methods:
        cells = by_slug[method.slug]
        for column, value in (
            ("nominal return", method.nominal_return),
            ("NLL", method.nll),
            ("certificate", method.certificate),
            ("shifted return", method.shifted_return),
        ):
            if value is not None:
                assert float(cells[LEADERBOARD_COLUMNS.index(column)]) == value.mean
    column = LEADERBOARD_COLUMNS.index("nominal return")
    before = _column_keys(browser, column)
    header = browser.find_elements(By.CSS_SELECTOR, "#leaderboard thead th button")[column]
    header.click()
    ascending = _column_keys(browser, column)
    assert ascending == sorted(before, key=float)
    header.click()
    descending = _column_keys(browser, column)
    assert descending == sorted(before, key=float, reverse=True) and descending != ascending
    assert header.find_element(By.XPATH, "..").get_attribute("aria-sort") == "descending"
    # filter by policy, then by protocol
    Select(browser.find_element(By.CSS_SELECTOR, 'select[data-filter="policy"]')).select_by_value("dnn")
    visible = browser.execute_script(
        "return [...document.querySelectorAll('#leaderboard tbody tr')].filter(r => !r.hidden).map(r => r.dataset.policy)"
    )
    assert visible == ["dnn"] * sum(m.policy == "dnn" for m in methods)
    status = browser.find_element(By.CSS_SELECTOR, ".shown").text
    assert status == f"{len(visible)} of {len(methods)} rows shown"
    assert [e for e in browser.get_log("browser") if e["level"] == "SEVERE"] == []


def test_pages_fit_a_phones_width(browser, site):
    phone = {"width": 390, "height": 844, "deviceScaleFactor": 2, "mobile": True}
    browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", phone)
    try:
        for page in ("index.html", task_path("pbvi/Swimmer-v0"), method_path(site.methods[0])):
            _open(browser, site.folder / page)
            width = browser.execute_script("return [document.documentElement.scrollWidth, window.innerWidth]")
            assert width == [390, 390], (page, width)  # wide tables scroll inside their box, not the page
    finally:
        browser.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})


def test_the_certificate_svg_is_the_reports_panel_with_a_series_per_source(tmp_path):
    from pbvi_bench.site.figures import certificate_svg

    def row(source, policy, valid, risk, bound, env="pbvi/Swimmer-v0"):
        return {"source": source, "task": "pbvi/Swimmer-v0", "env": env, "policy": policy, "config": "default",
                "cert_valid": valid, "cert_risk_val": risk, "cert_bound": bound}  # fmt: skip

    rows = pd.DataFrame(
        [
            row("reference:leaderboard", "pbb", True, 0.20, 0.25),
            row("reference:leaderboard", "pbb", True, 0.30, 0.35, env="pbvi/SwimmerHeavy-v0"),
            row("mine", "pbb", False, 0.22, 0.24),
            row("mine", "dnn", True, 0.40, 0.50),
            row("mine", "dnn", False, 0.41, 0.52),
        ]
    )
    path = tmp_path / "certificate.svg"
    assert certificate_svg(rows, "pbvi/Swimmer-v0", path)
    text = path.read_text(encoding="utf-8")
    # the labels of the report's panel: validity per series, yours apart from the reference
    for label in ("pbb default<", "pbb (yours) default (not valid)", "dnn (yours) default (1 of 2 valid)",
                  "shifted env (outside the assumption)", "Swimmer-v0: certified bound against held-out risk"):  # fmt: skip
        assert label in text, label
    assert not certificate_svg(rows.assign(cert_bound=float("nan")), "pbvi/Swimmer-v0", tmp_path / "none.svg")


def test_the_generalization_svg_is_the_reports_panel_with_your_series_dashed(tmp_path):
    from pbvi_bench.site.figures import generalization_svg

    envs = {"pbvi/Swimmer-v0": ("nominal", None), "pbvi/SwimmerTorso2-v0": ("ladder", 2.0),
            "pbvi/SwimmerHeavy-v0": ("paper-shift", 4.0)}  # fmt: skip
    rows = pd.DataFrame(
        [
            {"source": source, "task": "pbvi/Swimmer-v0", "env": env, "env_role": role, "shift_value": value,
             "policy": policy,
             "config": config, "config_hash": "c" * 12, "protocol_hash": "p" * 12,
             "protocol": "train[config];episodes=100", "episodes": 100, "overrides": "", "seed": seed,
             "return_mean": 300.0 - 100 * (env != "pbvi/Swimmer-v0") + seed}
            for source in ("reference:leaderboard", "mine")
            for policy, config in (("dnn", "default"), ("bvi", "C1"))
            for env, (role, value) in envs.items()
            for seed in range(3)
        ]
    )  # fmt: skip
    path = tmp_path / "generalization.svg"
    assert generalization_svg(rows, "pbvi/Swimmer-v0", path)
    text = path.read_text(encoding="utf-8")
    # the reference's six series (bvi C1 is not one), every one of yours, the paper's points
    for label in (
        "dnn default<",
        "dnn (yours) default<",
        "bvi (yours) C1<",
        "paper: ours",
        "SwimmerHeavy-v0",
    ):
        assert label in text, label
    assert "bvi C1<" not in text
    no_shift = rows[rows["env"] == "pbvi/Swimmer-v0"]
    assert not generalization_svg(no_shift, "pbvi/Swimmer-v0", tmp_path / "none.svg")
