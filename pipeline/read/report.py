"""The report page of a sweep: SWEEP/tables/report.html, one self-contained HTML file.

It shows what the sweep folder holds, whatever that is: every Markdown table in tables/
(Tables 1 and 3 first, then the comparison with the paper, the ablations, then any other
table in name order, so tables added later appear without a change here), every figure in
figures/ (in the order of the figure registry, `pipeline.read.figures.FIGURES`, with its
captions; PNG embedded as a data URI, so the page works from MLflow, a mail or a copy),
the CSV-only tables (the numbers behind figures) and tables/NOTES.md. It carries no
timestamp and no absolute path: the same sweep gives the same bytes wherever it lies.

A small script marks each figure once the page has loaded (`data-loaded="true"` when the
browser decoded it, naturalWidth > 0) and counts them on <body data-figures-loaded="k/n">,
which is how the tests check the page in a real headless browser.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from pathlib import Path
from typing import Any

REPORT_NAME = "report.html"
NOTES_NAME = "NOTES.md"
# Sections of known tables (stems in tables/), in page order; other tables follow.
SECTIONS = (("Results", ("table1", "table3")),
            ("Comparison with the paper", ("paper_comparison", "asa_vs_best_baseline")),
            ("Ablations", ("ablations", "scale")))
SUB_ITEM = '<li style="margin-left:1.5em">'
NUMERIC = re.compile(r"^[-+]?[\d.,]+(\s*±\s*[\d.,]+)?\*?%?$|^-$")

STYLE = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;color:#1d1d1f;
background:#fafafa;line-height:1.45}
header{background:#1f3b57;color:#fff;padding:18px 28px}
header h1{margin:0 0 4px;font-size:1.5em}
header p{margin:0;opacity:.9}
nav{background:#fff;border-bottom:1px solid #ddd;padding:8px 28px;position:sticky;top:0;z-index:2}
nav a{margin-right:16px;color:#1f5f99;text-decoration:none;font-size:.95em}
main{padding:8px 28px 40px;max-width:1400px}
h2{border-bottom:2px solid #1f3b57;padding-bottom:4px;margin-top:32px}
h3{margin:22px 0 8px;font-size:1.05em}
.scroll{overflow-x:auto;background:#fff;border:1px solid #ddd;border-radius:4px}
table{border-collapse:collapse;font-size:.88em;min-width:50%}
th,td{padding:4px 10px;border-bottom:1px solid #eee;white-space:nowrap;text-align:left}
th{background:#eef2f6;position:sticky;top:0}
td.num{text-align:right;font-variant-numeric:tabular-nums}
tr:nth-child(even) td{background:#f8f9fb}
ul.notes{font-size:.88em;color:#444;margin:6px 0 0}
figure{margin:18px 0 30px;background:#fff;border:1px solid #ddd;border-radius:4px;padding:10px}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{font-size:.88em;color:#444;margin-top:6px}
.missing{color:#a33}
"""

SCRIPT = """
function markFigures() {
  var images = document.images, loaded = 0;
  for (var i = 0; i < images.length; i++) {
    var ok = images[i].complete && images[i].naturalWidth > 0;
    images[i].setAttribute('data-loaded', ok ? 'true' : 'false');
    if (ok) loaded++;
  }
  document.body.setAttribute('data-figures-loaded', loaded + '/' + images.length);
}
window.addEventListener('load', markFigures);
"""


def report_path(sweep_dir: str | os.PathLike) -> Path:
    return Path(sweep_dir) / "tables" / REPORT_NAME


# ----------------------------------------------------------------------------- Markdown


def _cell(text: str, header: bool) -> str:
    tag = "th" if header else "td"
    css = ' class="num"' if not header and NUMERIC.match(text.strip()) else ""
    return f"<{tag}{css}>{html.escape(text.strip())}</{tag}>"


def _table_html(lines: list[str]) -> str:
    rows = [[c for c in line.strip().strip("|").split("|")] for line in lines]
    body = [r for i, r in enumerate(rows) if i != 1 or not all(set(c.strip()) <= set("-:")
                                                              for c in r)]
    out = ['<div class="scroll"><table>']
    for i, row in enumerate(body):
        out.append("<tr>" + "".join(_cell(c, i == 0) for c in row) + "</tr>")
    out.append("</table></div>")
    return "\n".join(out)


def markdown_html(text: str, drop_notes: set[str] = frozenset(), level: int = 3) -> str:
    """The subset of Markdown that tables/*.md use: `#` headings, pipe tables, `- ` and
    `  - ` bullets, paragraphs. Bullets found in `drop_notes` (the sweep's NOTES.md, which
    the page shows once) are left out, and a 'Notes:' line that is left with nothing."""
    blocks: list[str] = []
    lines = text.splitlines()
    i = 0
    pending_label: str | None = None
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if line.startswith("#"):
            depth = len(line) - len(line.lstrip("#"))
            tag = f"h{min(6, level + depth - 1)}"
            blocks.append(f"<{tag}>{html.escape(line.lstrip('#').strip())}</{tag}>")
            i += 1
        elif line.lstrip().startswith("|"):
            chunk = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                chunk.append(lines[i])
                i += 1
            blocks.append(_table_html(chunk))
        elif line.lstrip().startswith("- "):
            items = []
            while i < len(lines) and lines[i].lstrip().startswith("- "):
                items.append(lines[i])
                i += 1
            kept = [x for x in items if x.strip() not in drop_notes]
            if kept:
                if pending_label:
                    blocks.append(f"<p>{html.escape(pending_label)}</p>")
                blocks.append('<ul class="notes">' + "".join(
                    (SUB_ITEM if x.startswith("  ") else "<li>")
                    + f"{html.escape(x.strip()[2:])}</li>" for x in kept) + "</ul>")
            pending_label = None
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].lstrip().startswith(
                    ("|", "- ", "#")):
                para.append(lines[i].strip())
                i += 1
            text_block = " ".join(para)
            if text_block.rstrip(":") == "Notes":
                pending_label = text_block
            else:
                blocks.append(f"<p>{html.escape(text_block)}</p>")
    return "\n".join(blocks)


def _csv_html(path: Path) -> str:
    import pandas as pd

    frame = pd.read_csv(path)
    lines = ["| " + " | ".join(map(str, frame.columns)) + " |",
             "|" + "|".join("---" for _ in frame.columns) + "|"]
    for row in frame.itertuples(index=False):
        cells = [f"{v:.2f}" if isinstance(v, float) else ("-" if v is None else str(v))
                 for v in row]
        lines.append("| " + " | ".join("-" if c == "nan" else c for c in cells) + " |")
    return _table_html(lines)


# ----------------------------------------------------------------------------- the page


def _sweep_facts(sweep_dir: Path) -> tuple[str, list[str]]:
    """(sweep name, lines for the page's header) from manifest.json and tables/report.json."""
    name = sweep_dir.resolve().name
    facts = []
    try:
        manifest = json.loads((sweep_dir / "manifest.json").read_text())
        name = manifest.get("name") or name
        jobs = manifest.get("jobs") or {}
        config = manifest.get("config_path")
        facts.append(f"{len(jobs)} jobs planned" + (f" from {Path(config).name}" if config
                                                   else ""))
    except (OSError, ValueError, AttributeError):
        pass
    try:
        summary = json.loads((sweep_dir / "tables" / "report.json").read_text())
        facts.append(f"{summary.get('n_jobs', 0)} finished")
        failed = summary.get("failed") or {}
        if failed:
            facts.append(f"{len(failed)} failed")
        unfinished = (summary.get("missing") or {}).get("unfinished") or []
        if unfinished:
            facts.append(f"{len(unfinished)} not finished")
    except (OSError, ValueError, AttributeError):
        facts.append("no tables yet (run `fleetpipe aggregate SWEEP`)")
    return name, facts


def _figure_html(png: Path) -> str:
    """A figure of figures/ with its caption from the registry (`pipeline.read.figures.
    FIGURES`; an unknown file is captioned with its name)."""
    from pipeline.read.figures import figure_info

    data = base64.b64encode(png.read_bytes()).decode("ascii")
    pdf = png.with_suffix(".pdf")
    info = figure_info(png.stem)
    caption = f"{info.name}: {info.caption}" if info is not None else png.stem
    links = f' · <a href="../figures/{html.escape(pdf.name)}">PDF</a>' if pdf.is_file() else ""
    return (f'<figure id="{html.escape(png.stem)}"><img src="data:image/png;base64,{data}" '
            f'alt="{html.escape(caption)}"><figcaption>{html.escape(caption)} · '
            f"figures/{html.escape(png.name)}{links}</figcaption></figure>")


def _figure_files(figures_dir: Path) -> list[Path]:
    """The PNGs in figures/: the registry's in its order, then any others by name."""
    from pipeline.read.figures import FIGURES

    if not figures_dir.is_dir():
        return []
    found = {p.stem: p for p in sorted(figures_dir.glob("*.png"))}
    known = [found.pop(info.stem) for info in FIGURES if info.stem in found]
    return known + list(found.values())


def build_report(sweep_dir: str | os.PathLike) -> str:
    """The page's HTML for the sweep folder as it is now."""
    sweep_dir = Path(sweep_dir)
    tables_dir, figures_dir = sweep_dir / "tables", sweep_dir / "figures"
    markdown = {p.stem: p for p in sorted(tables_dir.glob("*.md")) if p.name != NOTES_NAME}
    notes_path = tables_dir / NOTES_NAME
    notes_text = notes_path.read_text() if notes_path.is_file() else ""
    drop = {line.strip() for line in notes_text.splitlines() if line.lstrip().startswith("- ")}
    name, facts = _sweep_facts(sweep_dir)

    sections: list[tuple[str, str, str]] = []  # (anchor, title, body)
    used: set[str] = set()
    for title, stems in SECTIONS:
        parts = [markdown_html(markdown[s].read_text(), drop) for s in stems if s in markdown]
        used.update(s for s in stems if s in markdown)
        if parts:
            sections.append((re.sub(r"\W+", "-", title.lower()), title, "\n".join(parts)))
    others = [stem for stem in markdown if stem not in used]
    if others:
        sections.append(("more-tables", "More tables", "\n".join(
            markdown_html(markdown[s].read_text(), drop) for s in others)))
    pngs = _figure_files(figures_dir)
    if pngs:
        sections.append(("figures", "Figures", "\n".join(_figure_html(p) for p in pngs)))
    else:
        sections.append(("figures", "Figures", '<p class="missing">No figures in figures/ '
                         "(run `fleetpipe aggregate SWEEP`).</p>"))
    csv_only = [p for p in sorted(tables_dir.glob("*.csv")) if p.stem not in markdown]
    if csv_only:
        sections.append(("data", "Numbers behind the figures", "\n".join(
            f"<h3>{html.escape(p.name)}</h3>{_csv_html(p)}" for p in csv_only)))
    if notes_text:
        sections.append(("notes", "Notes", markdown_html(notes_text, level=3)))

    nav = "".join(f'<a href="#{a}">{html.escape(t)}</a>' for a, t, _ in sections)
    body = "\n".join(f'<section id="{a}"><h2>{html.escape(t)}</h2>\n{b}\n</section>'
                     for a, t, b in sections)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>fleetpipe sweep {html.escape(name)}</title><style>{STYLE}</style>"
            f"<script>{SCRIPT}</script></head>\n<body>\n"
            f"<header><h1>fleetpipe sweep {html.escape(name)}</h1>"
            f"<p>{html.escape(', '.join(facts))}. Tables, figures and the comparison with "
            "\"Fleet Supervisor Allocation: A Submodular Maximization Approach\".</p></header>\n"
            f"<nav>{nav}</nav>\n<main>\n{body}\n</main>\n</body></html>\n")


def write_report(sweep_dir: str | os.PathLike) -> Path:
    """Write SWEEP/tables/report.html (atomically); returns its path."""
    from tasks.atomic import write_text_atomic

    path = report_path(sweep_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(path, build_report(sweep_dir))


def aggregate_with_report(sweep_dir: str | os.PathLike, figures: bool = True) -> dict[str, Any]:
    """`pipeline.read.aggregate.aggregate_sweep`, then the report page over what it wrote;
    the result gains `report` (the page's path)."""
    from pipeline.read.aggregate import aggregate_sweep

    result = aggregate_sweep(sweep_dir, figures=figures)
    result["report"] = str(write_report(sweep_dir))
    return result
