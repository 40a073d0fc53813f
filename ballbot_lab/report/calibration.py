"""`report --table calibration`: each fitted Free Fall cell, the thesis' value beside ours."""

from __future__ import annotations

import pandas as pd

from ballbot_lab.core.errors import UserError
from ballbot_lab.falls.calibrate import PARAMETERS, Residual, targets_met
from ballbot_lab.humanoid.metrics import HEADERS
from ballbot_lab.store.calibrations import CalibrationRecord

TABLE_ID = "calibration"
TOLERANCE = 0.15
"""The issue's target for the mean and p95 cells."""


def calibration_report(record: CalibrationRecord | None, name: str | None) -> tuple[str, pd.DataFrame, list[str]]:
    """(title, frame, notes): one row per cell (configuration, metric): thesis, ours, relative error."""
    if record is None:
        which = f"named {name!r} " if name else ""
        raise UserError(f"no calibration {which}is stored; run `ballbot-lab calibrate --to thesis`")
    residuals = [Residual(r["configuration"], r["metric"], r["target"], r["ours"]) for r in record.residuals]
    frame = pd.DataFrame(
        {
            "Configuration": [r.configuration for r in residuals],
            "Cell": [HEADERS[r.metric] for r in residuals],
            "Thesis [kN]": [f"{r.target / 1e3:.2f}" for r in residuals],
            "Ours [kN]": [f"{r.ours / 1e3:.2f}" for r in residuals],
            "Relative error": [f"{100 * r.relative_error:+.1f} %" for r in residuals],
        }
    )
    settings = record.settings
    met = targets_met(residuals, TOLERANCE)
    docs = {p.name: p.doc for p in PARAMETERS}
    fitted = ", ".join(
        f"{k} = {record.params[k]:.4g}" + ("" if k in settings.get("fit", []) else " (fixed)") for k in docs
    )
    notes = [
        f"Calibration {record.name!r} ({record.created_at:%Y-%m-%d %H:%M} UTC, "
        f"code {record.versions.get('git_commit')}): "
        f"{settings.get('trials')} trials of {settings.get('falls')} falls per configuration "
        f"({settings.get('optimiser')}), "
        f"residuals measured on {settings.get('final_falls')} falls per configuration at {settings.get('hz'):g} Hz.",
        f"Objective (mean of ln(ours/thesis)^2 over the cells): {record.objective:.4f}.",
        f"Fitted: {fitted}.",
        f"Mean and p95 within {TOLERANCE:.0%} in every configuration: {'yes' if met['mean_p95_within'] else 'no'}; "
        f"left_bent mean above right_bent's, as in the thesis: {'yes' if met['left_right_sign'] else 'no'}.",
        "A calibration of our stand-in robot, not of the thesis' Miroki (docs/model.md).",
    ]
    return f"Calibration {record.name!r}: the thesis' Free Fall rows (Tables 3.5-3.8) against ours", frame, notes
