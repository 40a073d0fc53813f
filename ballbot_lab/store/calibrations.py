"""Stored calibrations (table `calibrations`): save one under its name, read them back."""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from ballbot_lab.store.models import Calibration


@dataclass(frozen=True)
class CalibrationRecord:
    """A calibration as stored: fitted values, objective, per-cell residuals, how and with what code."""

    name: str
    target: str
    objective: float
    params: dict[str, float]
    residuals: list[dict[str, Any]]
    settings: dict[str, Any]
    versions: dict[str, Any]
    created_at: datetime


def save_calibration(session: Session, record: CalibrationRecord) -> None:
    """Store `record`, replacing a calibration of the same name."""
    session.execute(delete(Calibration).where(Calibration.name == record.name))
    session.add(
        Calibration(
            name=record.name,
            target=record.target,
            objective=record.objective,
            params_json=json.dumps(record.params, sort_keys=True),
            residuals_json=json.dumps(record.residuals),
            settings_json=json.dumps(record.settings, sort_keys=True),
            versions_json=json.dumps(record.versions, sort_keys=True),
            created_at=record.created_at,
        )
    )


def get_calibration(session: Session, name: str) -> CalibrationRecord | None:
    row = session.scalar(select(Calibration).where(Calibration.name == name))
    return None if row is None else _record(row)


def list_calibrations(session: Session) -> list[CalibrationRecord]:
    """Every stored calibration, newest first."""
    rows = session.scalars(select(Calibration).order_by(Calibration.created_at.desc(), Calibration.id.desc()))
    return [_record(r) for r in rows]


def now() -> datetime:
    return datetime.now(UTC)


def _record(row: Calibration) -> CalibrationRecord:
    return CalibrationRecord(
        name=row.name,
        target=row.target,
        objective=row.objective,
        params=json.loads(row.params_json),
        residuals=json.loads(row.residuals_json),
        settings=json.loads(row.settings_json),
        versions=json.loads(row.versions_json),
        created_at=row.created_at,
    )
