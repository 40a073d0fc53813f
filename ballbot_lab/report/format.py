"""Render a report DataFrame as a terminal table, Markdown, LaTeX (booktabs) or CSV."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass

import pandas as pd
from rich.console import Console
from rich.markup import escape
from rich.table import Table

FORMATS = ("table", "markdown", "latex", "csv")


@dataclass(frozen=True)
class Report:
    """A table ready to render: `frame` holds the cells as printed; `numbers`, where given, holds
    the same rows as plain numbers, one column per quantity, and replaces `frame` in CSV output;
    `label`, the table's name (`report --table`), becomes its LaTeX `\\label{tab:<label>}`."""

    title: str
    frame: pd.DataFrame
    notes: list[str]
    numbers: pd.DataFrame | None = None
    label: str = ""


def render_report(report: Report, fmt: str) -> str:
    """`render` of a report: CSV gets its numbers where it has them, so that the columns parse."""
    frame = report.numbers if fmt == "csv" and report.numbers is not None else report.frame
    return render(frame, fmt, report.title, report.notes, label=report.label)


def render(df: pd.DataFrame, fmt: str, title: str, notes: list[str], *, label: str = "") -> str:
    """One string for the chosen format; `notes` (caveats, sweeps to run) follow the table. LaTeX
    numbers the table itself: a title's own "Table 3.5: " is dropped from the caption and becomes
    `\\label{tab:3.5}` (or `label`, where given)."""
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "markdown":
        cell = _md
        head = "| " + " | ".join(cell(c) for c in df.columns) + " |\n|" + "|".join("---" for _ in df.columns) + "|\n"
        body = "".join("| " + " | ".join(cell(v) for v in row) + " |\n" for row in df.itertuples(index=False))
        return f"**{title}**\n\n{head}{body}" + "".join(f"\n{n}\n" for n in notes)
    if fmt == "latex":
        return _latex(df, title, notes, label)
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


# "Table 3.5: caption" or "Table 3.5 - caption": the thesis' number, which LaTeX would print again.
_NUMBERED = re.compile(r"^Table\s+([0-9A-Za-z.]+)\s*[:\-]\s*")


def _latex(df: pd.DataFrame, title: str, notes: list[str], label: str = "") -> str:
    cols = "l" + "r" * (len(df.columns) - 1)
    esc = _tex
    numbered = _NUMBERED.match(title)
    caption = title[numbered.end() :] if numbered else title
    label = label or (numbered.group(1) if numbered else "")
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{esc(caption)}}}" + (rf"\label{{tab:{_label(label)}}}" if label else ""),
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


_TEX_CHARS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "_": r"\_",
    "#": r"\#",
    "$": r"\$",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # OT1, LaTeX's default font encoding, prints < > | as other glyphs
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    # a backtick is an opening quote in TeX: `x` would print as 'x'
    "`": r"\textasciigrave{}",
}


def _tex(text: str) -> str:
    """`text` as LaTeX that prints it: special characters escaped, a `code span` (a command in a
    note) set in \\texttt, a norm ||F|| as $\\|$F$\\|$."""
    parts = re.split(r"`([^`]+)`", text)  # odd parts: the insides of code spans
    return "".join(rf"\texttt{{{_tex_chars(p)}}}" if i % 2 else _tex_chars(p) for i, p in enumerate(parts))


def _tex_chars(text: str) -> str:
    norms = text.split("||")
    return r"$\|$".join("".join(_TEX_CHARS.get(c, c) for c in part) for part in norms)


def _label(name: str) -> str:
    """A \\label key: letters, digits, '.', '-' and ':' kept, anything else as '-'."""
    return re.sub(r"[^0-9A-Za-z.:-]", "-", name)


def newtons(value: float | None) -> str:
    """Thesis style: 8.04e3 N -> '8.04e3 N'; missing -> '-'."""
    if value is None or pd.isna(value):
        return "-"
    return f"{value:.2e}".replace("e+0", "e").replace("e+", "e") + " N"
