"""Rendering tables: Markdown, LaTeX (booktabs) and CSV, written atomically.

The numbers come from `pipeline.read.results`; names are shown through `pipeline.read.labels`.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline.read.labels import label as _label
from pipeline.read.results import METRICS, TASKS, _order
from tasks.atomic import write_text_atomic


def _fmt(mean: float, std: float, digits: int = 2) -> str:
    if mean != mean:  # NaN
        return "-"
    if std != std:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _fmt_num(value: float, digits: int = 2) -> str:
    return "-" if value is None or value != value else f"{value:.{digits}f}"


def _wide_cells(table: pd.DataFrame, row_keys: list[str], short: set[tuple]) -> tuple[
        list[str], list[list[str]]]:
    """Header and rows of a paper-style wide table: one row per `row_keys` value, for each
    task a RoHE and a cumulative-success column with 'mean ± std' (* = fewer seeds)."""
    tasks = _order(table["task"], TASKS)
    header = [k.capitalize() for k in row_keys]
    for task in tasks:
        header += [f"{_label(task)} RoHE", f"{_label(task)} Cum. success"]
    rows = []
    index = table.set_index([*row_keys, "task"])
    row_values = table[row_keys].drop_duplicates().itertuples(index=False, name=None)
    for values in row_values:
        row = [_label(v) for v in values]
        for task in tasks:
            key = (*values, task)
            if key not in index.index:
                row += ["-", "-"]
                continue
            cell = index.loc[key]
            mark = "*" if key in short else ""
            row += [_fmt(cell["rohe_mean"], cell["rohe_std"]) + mark,
                    _fmt(cell["cumulative_success_mean"], cell["cumulative_success_std"]) + mark]
        rows.append(row)
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _tex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"),
                 ("#", r"\#"), ("$", r"\$")):
        text = text.replace(a, b)
    return text.replace("±", r"$\pm$")


def latex_table(header: list[str], rows: list[list[str]], caption: str, notes: list[str],
                n_key_columns: int) -> str:
    """A booktabs table (needs \\usepackage{booktabs}); notes go in leading % comments."""
    spec = "l" * n_key_columns + "r" * (len(header) - n_key_columns)
    lines = [f"% {_tex_escape(n)}" for n in notes]
    lines += [r"\begin{table}[t]", r"\centering", r"\small", rf"\begin{{tabular}}{{{spec}}}",
              r"\toprule", " & ".join(_tex_escape(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex_escape(c) for c in r) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{_tex_escape(caption)}}}",
              r"\end{table}"]
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> Path:
    return write_text_atomic(path, text)


def _write_csv(path: Path, frame: pd.DataFrame) -> Path:
    return _write_text(path, frame.to_csv(index=False, lineterminator="\n"))


def _write_table(tables_dir: Path, stem: str, frame: pd.DataFrame, header: list[str],
                 rows: list[list[str]], caption: str, notes: list[str],
                 n_key_columns: int) -> list[Path]:
    md = f"# {caption}\n\n" + markdown_table(header, rows)
    if notes:
        md += "\nNotes:\n\n" + "\n".join(
            n if n.startswith("  - ") else f"- {n}" for n in notes) + "\n"
    return [_write_csv(tables_dir / f"{stem}.csv", frame),
            _write_text(tables_dir / f"{stem}.md", md),
            _write_text(tables_dir / f"{stem}.tex",
                        latex_table(header, rows, caption, notes, n_key_columns))]


def _comparison_rows(comp: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    header = ["Network", "Policy", "Task", "Seeds", "RoHE (ours)", "RoHE (paper)",
              "Cum. success (ours)", "Cum. success (paper)"]
    rows = [[_label(r.network) if r.network != "mean" else "mean of networks",
             _label(r.policy), _label(r.task), str(int(r.n_seeds)), _fmt_num(r.ours_rohe),
             _fmt_num(r.paper_rohe), _fmt_num(r.ours_cumulative_success),
             _fmt_num(r.paper_cumulative_success)] for r in comp.itertuples()]
    return header, rows


def _ratio_rows(ratios: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    header = ["Network", "Task", "Metric", "Best baseline (ours)", "ASA / best (ours)",
              "n-ASA / best (ours)", "Best baseline (paper)", "ASA / best (paper)",
              "n-ASA / best (paper)"]
    rows = []
    for r in ratios.itertuples():
        rows.append([_label(r.network) if r.network != "mean" else "mean of networks",
                     _label(r.task), dict(METRICS)[r.metric],
                     _label(r.best_baseline_ours) if isinstance(r.best_baseline_ours, str)
                     else "-", _fmt_num(r.asa_ratio_ours), _fmt_num(r.n_asa_ratio_ours),
                     _label(r.best_baseline_paper) if isinstance(r.best_baseline_paper, str)
                     else "-", _fmt_num(r.asa_ratio_paper), _fmt_num(r.n_asa_ratio_paper)])
    return header, rows
