"""The transcribed thesis values (`core/thesis.py`) against the thesis text, cell by cell.

The text is parsed here, in the test, never at import time of the package: the transcription is
written by hand and this test is what keeps it honest.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from ballbot_lab.core import thesis
from ballbot_lab.humanoid.metrics import METRICS

THESIS = Path(__file__).resolve().parents[2] / "shared" / "seeds" / "000_db02c05c04cbd4fd.txt"

# A printed cell: "$5.62 \cdot 10^3 N$ 30.06%" (the reduction is absent in Free Fall rows).
CELL = re.compile(
    r"\$\s*(?P<mant>-?\d+(?:\.\d+)?)\s*\\cdot\s*10\^\{?(?P<exp>-?\d+)\}?\s*N\s*\$"
    r"(?:\s*(?P<red>-?\d+(?:\.\d+)?)\s*%)?"
)
CAPTION = re.compile(r"^Table (3\.(?:[5-9]|1[0-2])): (.+)$")
FIGURE = re.compile(r"^Figure (A\.[1-8]): (.+)$")

# Cells whose printed reduction disagrees with (free - value) / free * 100 by more than 0.1 points
# beyond what the three-significant-figure rounding of the printed values allows, keyed
# (table, row, column index) -> reason. There are none: every one of the 8 x 6 x 5 = 240 reductions
# is consistent (all within 0.005, the rounding of the printed percentage, of the interval the
# rounding allows). Compared naively with the printed, rounded values, 57 cells differ by more than
# 0.1 (up to 0.9 points, e.g. Table 3.12 Baseline mean: printed 1.01e4 N vs free 5.22e3 N gives
# -93.49%, printed -92.59%); that is rounding of the values, not an error in the thesis.
INCONSISTENT: dict[tuple[str, str, int], str] = {}

TEST_PHRASES = {
    "along": "both arms along the body",
    "left_bent": "left arm bent",
    "right_bent": "right arm bent",
    "both_bent": "both arms bent",
}


def _text() -> str:
    if not THESIS.is_file():
        pytest.skip(f"thesis text not found at {THESIS} (expected a copy of shared/ beside the repository)")
    return THESIS.read_text(encoding="utf-8")


def _parse(text: str) -> tuple[dict[str, dict[str, list[tuple[str, str, str | None]]]], dict[str, str]]:
    """{table: {row label: [(mantissa, exponent, reduction or None) x 5]}} and {table: caption}."""
    tables: dict[str, dict] = {}
    captions: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        m = CAPTION.match(line.strip())
        if m:
            current = m.group(1)
            captions[current] = m.group(2).strip()
            tables[current] = {}
            continue
        if current is None:
            continue
        if line.startswith("#"):
            if line.strip() != "### 3.3. Results":  # a new section ends the table; the page head does not
                current = None
            continue
        cells = CELL.findall(line)
        if cells:
            label = re.sub(r"<b>\s*Reduction\s*</b>", "", line.split("\t")[0]).strip()
            assert label not in tables[current], f"Table {current}: row {label!r} twice"
            tables[current][label] = [(mant, exp, red or None) for mant, exp, red in cells]
    return tables, captions


@pytest.fixture(scope="module")
def parsed() -> tuple[dict, dict]:
    return _parse(_text())


def _value(mant: str, exp: str) -> float:
    return float(mant) * 10.0 ** int(exp)


def _half_ulp(mant: str, exp: str) -> float:
    """Half a unit in the last printed digit of the value."""
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10.0 ** (int(exp) - decimals)


def test_every_table_and_row_is_transcribed(parsed):
    tables, _ = parsed
    assert sorted(tables, key=lambda t: int(t.split(".")[1])) == list(thesis.CH3_TABLES)
    for table_id, rows in tables.items():
        assert tuple(rows) == thesis.CH3_ROWS, f"Table {table_id}: rows {list(rows)}"
        assert tuple(thesis.CH3_TABLES[table_id]["rows"]) == thesis.CH3_ROWS
        for label, cells in rows.items():
            assert len(cells) == len(METRICS), f"Table {table_id} {label}: {len(cells)} cells"


def test_every_cell_matches_the_text(parsed):
    tables, _ = parsed
    checked = 0
    for table_id, rows in tables.items():
        for label, cells in rows.items():
            ours = thesis.CH3_TABLES[table_id]["rows"][label]
            assert len(ours["values"]) == len(METRICS)
            for j, (mant, exp, red) in enumerate(cells):
                where = f"Table {table_id}, {label}, {METRICS[j]}"
                assert math.isclose(ours["values"][j], _value(mant, exp), rel_tol=1e-12), (
                    f"{where}: value {ours['values'][j]} vs thesis {mant}e{exp}"
                )
                checked += 1
                if label == "Free Fall":
                    assert red is None, f"{where}: the thesis prints a reduction for Free Fall"
                    continue
                assert red is not None, f"{where}: no reduction printed"
                assert ours["reductions"] is not None and len(ours["reductions"]) == len(METRICS)
                assert ours["reductions"][j] == pytest.approx(float(red), abs=1e-9), (
                    f"{where}: reduction {ours['reductions'][j]} vs thesis {red}%"
                )
                checked += 1
            if label == "Free Fall":
                assert ours["reductions"] is None
    assert checked == 8 * (5 + 6 * 10)


def test_train_and_test_configurations_match_the_captions(parsed):
    _, captions = parsed
    for table_id, table in thesis.CH3_TABLES.items():
        caption = captions[table_id]
        assert thesis.CH3_CAPTIONS[table_id] == caption
        assert TEST_PHRASES[table["test"]] in caption, f"Table {table_id}: {caption}"
        assert (table["train"] == "mixed") == ("mixed" in caption)
        if table["train"] != "mixed":
            assert table["train"] == table["test"]
    assert [t["test"] for t in thesis.CH3_TABLES.values()] == list(TEST_PHRASES) * 2


def test_free_fall_matches_the_free_fall_rows(parsed):
    tables, _ = parsed
    for table_id, table in thesis.CH3_TABLES.items():
        printed = tuple(_value(m, e) for m, e, _ in tables[table_id]["Free Fall"])
        assert thesis.FREE_FALL[table["test"]] == pytest.approx(printed, rel=1e-12), f"Table {table_id}"
    for arms, table_id in thesis.FREE_FALL_TABLES.items():
        assert thesis.CH3_TABLES[table_id]["test"] == arms


def test_appendix_a_captions_match_the_text():
    text = _text()
    found = {m.group(1): m.group(2).strip() for m in map(FIGURE.match, map(str.strip, text.splitlines())) if m}
    assert found == thesis.APPENDIX_A_CAPTIONS
    for sub in thesis.APPENDIX_A_PANELS.values():
        pattern = r"\s+".join(map(re.escape, sub.split()))
        assert len(re.findall(pattern, text)) == 8, sub


def _reduction_interval(free: tuple[str, str], value: tuple[str, str]) -> tuple[float, float]:
    """Bounds of (free - value) / free * 100 over every pair of unrounded numbers that print as the
    given ones; P decreases with the value and increases with the free-fall value, so the corners
    bound it."""
    f, hf = _value(*free), _half_ulp(*free)
    v, hv = _value(*value), _half_ulp(*value)
    corners = [(ff - vv) / ff * 100.0 for ff in (f - hf, f + hf) for vv in (v - hv, v + hv)]
    return min(corners), max(corners)


def test_reductions_are_consistent_with_the_printed_values(parsed):
    tables, _ = parsed
    inconsistent = {}
    for table_id, rows in tables.items():
        free = rows["Free Fall"]
        for label, cells in rows.items():
            if label == "Free Fall":
                continue
            for j, (mant, exp, red) in enumerate(cells):
                lo, hi = _reduction_interval(free[j][:2], (mant, exp))
                if not lo - 0.1 <= float(red) <= hi + 0.1:
                    inconsistent[(table_id, label, j)] = f"printed {red}%, values allow [{lo:.2f}, {hi:.2f}]"
    unexplained = {k: v for k, v in inconsistent.items() if k not in INCONSISTENT}
    stale = set(INCONSISTENT) - set(inconsistent)
    assert not unexplained, (
        f"reductions the printed values cannot give (add to INCONSISTENT with a reason): {unexplained}"
    )
    assert not stale, f"INCONSISTENT lists cells that are consistent: {stale}"


def test_transcribed_reductions_follow_from_transcribed_values():
    """The same check on the package's own numbers (no text needed): a typo in one of the two
    would show here even if the text were missing."""
    for table_id, table in thesis.CH3_TABLES.items():
        free = table["rows"]["Free Fall"]["values"]
        for label, row in table["rows"].items():
            if label == "Free Fall":
                continue
            for j, (v, p) in enumerate(zip(row["values"], row["reductions"])):
                if (table_id, label, j) in INCONSISTENT:
                    continue
                hf, hv = (0.005 * 10.0 ** math.floor(math.log10(x)) for x in (free[j], v))
                bound = 100.0 * (hv / (free[j] - hf) + (v + hv) * hf / (free[j] - hf) ** 2)
                assert abs((free[j] - v) / free[j] * 100.0 - p) <= bound + 0.1, (table_id, label, METRICS[j])


def test_values_obey_the_order_of_the_metrics():
    """max ||F|| >= max F_z of the worst episode >= mean and 95th percentile >= F_z of the best."""
    for table_id, table in thesis.CH3_TABLES.items():
        for label, row in table["rows"].items():
            norm, worst, best, mean, p95 = row["values"]
            assert norm >= worst >= max(mean, p95) and min(mean, p95) >= best, (table_id, label)
