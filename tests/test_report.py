"""The report page: every table and figure of the sweep folder on one self-contained page,
built by `fleetpipe report` and checked in a real headless Chromium (every figure decoded,
a screenshot that is not blank)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from synthetic_sweep import make_sweep
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.read.report import aggregate_with_report, build_report, report_path, write_report
from pipeline.read.results import POLICIES

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                  "--virtual-time-budget=5000"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report") / "quick"
    make_sweep(folder, tasks=("ball_balance",), networks=("always", "mixed_scarce"),
               policies=POLICIES, seeds=(0, 1))
    aggregate_with_report(folder)
    return folder


@pytest.mark.slow
def test_the_page_holds_every_table_and_figure(sweep):
    page = report_path(sweep).read_text()
    pngs = sorted((sweep / "figures").glob("*.png"))
    assert len(pngs) >= 9
    assert page.count('<img src="data:image/png;base64,') == len(pngs)
    for png in pngs:
        assert f'id="{png.stem}"' in page
    for title in ("Table 1: RoHE and cumulative success", "Table 3: RoHE",
                  "Our numbers beside the paper", "ASA and n-ASA over the best baseline",
                  "gain_over_best_baseline.csv", "Comparison with the paper", "Notes"):
        assert title in page, title
    assert str(sweep) not in page and "src=\"file:" not in page  # self-contained
    assert page.count("<table>") >= 5
    # Each table's notes (the sweep's NOTES.md) appear once, not under every table.
    assert page.count("Std is the sample standard deviation over seeds") == 1


def test_a_new_table_appears_without_code_changes(sweep, tmp_path):
    copy = tmp_path / "quick"
    shutil.copytree(sweep, copy)
    (copy / "tables" / "claims.md").write_text(
        "# Claims of the paper, checked\n\n| Claim | Holds |\n|---|---|\n| ASA beats FD | yes |\n")
    write_report(copy)
    page = report_path(copy).read_text()
    assert "Claims of the paper, checked" in page and "<td>ASA beats FD</td>" in page
    assert page.index("More tables") < page.index('id="figures"')
    # Same folder, other place: the same bytes.
    assert build_report(sweep) == report_path(sweep).read_text()


@pytest.mark.slow
def test_report_command(sweep, tmp_path):
    result = CliRunner().invoke(app, ["report", str(sweep)])
    assert result.exit_code == 0, result.output
    assert f"report: {report_path(sweep).resolve()}" in result.output
    fresh = tmp_path / "fresh"  # jobs but no tables yet: built first
    make_sweep(fresh, tasks=("ball_balance",), networks=("always",), policies=("fd", "asa"),
               seeds=(0,))
    result = CliRunner().invoke(app, ["report", str(fresh)])
    assert result.exit_code == 0 and report_path(fresh).is_file()
    assert (fresh / "figures" / "fig03_rohe.png").is_file()


def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(CHROMIUM), *CHROMIUM_FLAGS,
                           f"--user-data-dir={tmp_path / 'profile'}", *args],
                          capture_output=True, text=True, timeout=180)


@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless check needs Debian's chromium "
                    "at /usr/bin/chromium (apt-get install -y chromium); .ci/run installs it")
def test_the_page_renders_in_headless_chromium(sweep, tmp_path):
    uri = report_path(sweep).resolve().as_uri()
    dom = _chromium(tmp_path, "--dump-dom", uri)
    assert dom.returncode == 0, dom.stderr[-2000:]
    n = len(list((sweep / "figures").glob("*.png")))
    assert f'data-figures-loaded="{n}/{n}"' in dom.stdout
    marks = re.findall(r'<img [^>]*data-loaded="(\w+)"', dom.stdout)
    assert marks == ["true"] * n
    shot = tmp_path / "report.png"
    result = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1280,4000", uri)
    assert result.returncode == 0 and shot.is_file(), result.stderr[-2000:]
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=np.int16)
    assert pixels.shape[:2] == (4000, 1280)
    # Not a blank page: the header band is dark, and much of the page is not background.
    assert pixels[:40].mean() < 120
    background = np.all(np.abs(pixels - pixels[-1, -1]) < 8, axis=-1)
    assert background.mean() < 0.9
