"""A clone stands alone: no tracked file reaches outside the repository, and every rule is
cited from the project's own docs/rules.md (no citation of rule files kept elsewhere)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = (".py", ".md", ".yaml", ".yml", ".toml", ".txt", ".sh", ".json", ".cfg",
                 ".ini", ".csv", ".lock", ".gitignore")
RULES = REPO / "docs" / "rules.md"

# Built from pieces so that this file does not match its own patterns.
SIBLING = re.compile(re.escape("..") + "/" + "shared")
OUTSIDE_ABSOLUTE = re.compile(r"(?<![\w.~-])/(?:" + "|".join(
    ("wo" + "rk", "ho" + "me", "ro" + "ot", "Us" + "ers", "mn" + "t", "sha" + "red",
     "scr" + "atch")) + r")/")
OLD_RULES = re.compile(r"(?<![A-Za-z0-9_])" + "SP" + "EC" + r"(?![A-Za-z0-9_])|"
                       + "TA" + r"SKS\.md|" + "RA" + r"Y\.md")
FILE_PARENTS = re.compile(r"Path\(__file__\)(?:\.resolve\(\))?\.parents\[(\d+)\]")
MD_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split("\0")
    out = []
    for name in names:
        path = REPO / name
        if name and name.endswith(TEXT_SUFFIXES) and path.is_file():
            out.append(path)
    return out


def read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return ""


def hits(pattern: re.Pattern, paths: list[Path]) -> list[str]:
    found = []
    for path in paths:
        for n, line in enumerate(read(path).splitlines(), 1):
            if pattern.search(line):
                found.append(f"{path.relative_to(REPO)}:{n}: {line.strip()[:120]}")
    return found


@pytest.fixture(scope="module")
def files() -> list[Path]:
    if not (REPO / ".git").exists():
        pytest.fail("tests/test_standalone.py needs the git checkout (git ls-files)")
    return tracked_text_files()


def test_no_tracked_file_refers_to_a_sibling_folder_of_the_checkout(files):
    assert not hits(SIBLING, files)


def test_no_tracked_file_names_an_absolute_path_outside_the_repository(files):
    assert not hits(OUTSIDE_ABSOLUTE, files)


def test_code_never_climbs_above_the_repository_root(files):
    """Path(__file__).parents[k] must stay inside the checkout."""
    bad = []
    for path in files:
        if path.suffix != ".py":
            continue
        depth = len(path.relative_to(REPO).parts) - 1  # folders between the root and the file
        for m in FILE_PARENTS.finditer(read(path)):
            if int(m.group(1)) > depth:
                bad.append(f"{path.relative_to(REPO)}: parents[{m.group(1)}]")
    assert not bad


def test_relative_markdown_links_stay_inside_the_repository(files):
    bad = []
    for path in files:
        if path.suffix != ".md":
            continue
        for target in MD_LINK.findall(read(path)):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL, or an anchor on the same page
            resolved = Path(os.path.normpath(path.parent / target.split("#")[0]))
            if REPO not in (resolved, *resolved.parents):
                bad.append(f"{path.relative_to(REPO)}: {target}")
    assert not bad


def test_no_comment_or_doc_cites_rule_files_kept_outside_the_repository(files):
    """Rules are cited as docs/rules.md#<anchor>; identifiers such as SPEC_FIELDS are code,
    not citations, and do not match."""
    assert not hits(OLD_RULES, files)


def test_every_cited_rule_anchor_exists(files):
    anchors = set(re.findall(r'<a id="([a-z0-9-]+)"></a>', RULES.read_text()))
    assert {"step-1-actions-and-signals", "policy-fd", "network-ookla", "departures"} <= anchors
    cited = re.compile(r"rules\.md#([a-z0-9][a-z0-9-]*)")
    missing = sorted({f"{path.relative_to(REPO)}: #{a}" for path in files
                      for a in cited.findall(read(path)) if a not in anchors})
    assert not missing
