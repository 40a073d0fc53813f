"""report/format: LaTeX leaves the numbering to LaTeX (a label, not "Table 3.5:" in the caption) and
escapes what TeX would misprint (backticks, < > |, braces); with pdflatex installed, every table
compiles in one document and LaTeX's own list of tables holds the captions without a second number."""

from __future__ import annotations

import re
import shutil
import subprocess

import pandas as pd
import pytest

from ballbot_lab.report.format import Report, render, render_report
from ballbot_lab.report.tables import TABLES, build_table
from ballbot_lab.store import open_store

FRAME = pd.DataFrame({"Method": ["Baseline"], "Max ||F||": ["5.60e3 N (30.0 % [25.0, 35.0])"]})
NOTE = "Missing rows: run `ballbot-lab sweep sweeps/ch3-quick.toml`; a lone ` and <its sweep> | ~ ^ $ { } & # _"


def test_a_numbered_title_becomes_a_label_and_leaves_the_caption():
    out = render(FRAME, "latex", "Table 3.5: Comparison of quantities", [])
    assert r"\caption{Comparison of quantities}\label{tab:3.5}" in out
    assert "Table 3.5" not in out
    labelled = render_report(Report("Free Fall: rows", FRAME, [], label="freefall"), "latex")
    assert r"\caption{Free Fall: rows}\label{tab:freefall}" in labelled
    assert r"\label" not in render(FRAME, "latex", "12 runs", [])


def test_notes_set_code_in_texttt_and_escape_what_tex_would_misprint():
    out = render(FRAME, "latex", "t", [NOTE])
    assert r"\texttt{ballbot-lab sweep sweeps/ch3-quick.toml}" in out
    assert "`" not in out and r"\textasciigrave{}" in out
    for escaped in (r"\textless{}its sweep\textgreater{}", r"\textbar{}", r"\textasciitilde{}", r"\$", r"\{", r"\}"):
        assert escaped in out, escaped
    assert r"Max $\|$F$\|$" in out


def test_build_table_labels_every_table_with_its_name(tmp_path):
    with open_store(str(tmp_path / "r.sqlite")) as store, store.session() as s:
        for name in ("freefall", "3.5", "4.4", "balance"):
            assert build_table(s, name).label == name
            assert rf"\label{{tab:{name}}}" in render_report(build_table(s, name), "latex")


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (texlive-latex-base)")
def test_every_table_compiles_with_pdflatex_numbered_once(tmp_path):
    with open_store(str(tmp_path / "r.sqlite")) as store, store.session() as s:
        tables = [render_report(build_table(s, name, paper=True), "latex") for name in TABLES if name != "calibration"]
    tables.append(render(FRAME, "latex", "Table 9.9: Special characters", [NOTE]))
    document = "\n".join(
        [r"\documentclass{article}", r"\usepackage{booktabs}", r"\begin{document}", *tables, r"\end{document}"]
    )
    (tmp_path / "tables.tex").write_text(document)
    proc = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 1000
    log = (tmp_path / "tables.log").read_text(errors="replace")
    assert "Undefined control sequence" not in log and "Missing character" not in log
    aux = (tmp_path / "tables.aux").read_text()
    assert r"\newlabel{tab:3.5}{{2}" in aux  # LaTeX's own number: the second table of the document
    captions = re.findall(r"\\numberline \{\d+\}\{(?:\\ignorespaces )?(.*?)\}\}", aux)
    assert len(captions) == len(tables) and not [c for c in captions if c.startswith("Table")]
