"""Render a report DataFrame as a terminal table, Markdown, LaTeX (booktabs) or CSV."""

from __future__ import annotations

import io
from dataclasses import dataclass

import pandas as pd
from rich.console import Console
from rich.markup import escape
from rich.table import Table

FORMATS = ("table", "markdown", "latex", "csv")


@dataclass(frozen=True)
class Report:
    """A table ready to render: `frame` holds the cells as printed; `numbers`, where given, holds
    the same rows as plain numbers, one column per quantity, and replaces `frame` in CSV output."""

    title: str
    frame: pd.DataFrame
    notes: list[str]
    numbers: pd.DataFrame | None = None


def render_report(report: Report, fmt: str) -> str:
    """`render` of a report: CSV gets its numbers where it has them, so that the columns parse."""
    frame = report.numbers if fmt == "csv" and report.numbers is not None else report.frame
    return render(frame, fmt, report.title, report.notes)


def render(df: pd.DataFrame, fmt: str, title: str, notes: list[str]) -> str:
    """One string for the chosen format; `notes` (caveats, sweeps to run) follow the table."""
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "markdown":
        cell = _md
        head = "| " + " | ".join(cell(c) for c in df.columns) + " |\n|" + "|".join("---" for _ in df.columns) + "|\n"
        body = "".join("| " + " | ".join(cell(v) for v in row) + " |\n" for row in df.itertuples(index=False))
        return f"**{title}**\n\n{head}{body}" + "".join(f"\n{n}\n" for n in notes)
    if fmt == "latex":
        return _latex(df, title, notes)
    # escaped: rich would read "[s]" or "[N]" in a cell as markup and drop it
    table = Table(title=escape(title), show_lines=False)
    for col in df.columns:
        table.add_column(escape(str(col)), justify="left" if col == df.columns[0] else "right")
    for row in df.itertuples(index=False):
        table.add_row(*(escape(str(v)) for v in row))
    buf = io.StringIO()
    console = Console(file=buf, width=200, force_terminal=False, color_system=None)
    console.print(table)
    for n in notes:
        console.print(escape(n))
    return buf.getvalue()


def _latex(df: pd.DataFrame, title: str, notes: list[str]) -> str:
    cols = "l" + "r" * (len(df.columns) - 1)
    esc = _tex
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{esc(title)}}}",
        rf"\begin{{tabular}}{{{cols}}}",
        r"\toprule",
        " & ".join(esc(str(c)) for c in df.columns) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(esc(str(v)) for v in row) + r" \\" for row in df.itertuples(index=False)]
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [rf"\par\footnotesize {esc(n)}" for n in notes]
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def _md(value: object) -> str:
    """A Markdown table cell: a literal '|' (as in ||F||) would end the cell."""
    return str(value).replace("|", "\\|")


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"), ("||", r"$\|$")):
        text = text.replace(a, b)
    return text


def newtons(value: float | None) -> str:
    """Thesis style: 8.04e3 N -> '8.04e3 N'; missing -> '-'."""
    if value is None or pd.isna(value):
        return "-"
    return f"{value:.2e}".replace("e+0", "e").replace("e+", "e") + " N"
