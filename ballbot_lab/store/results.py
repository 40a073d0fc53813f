"""What runs produce: metrics, artifacts, free-fall episodes and their per-body forces.

Every function takes the caller's Session and returns plain tuples or frozen records.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from sqlalchemy import delete, insert, select
from sqlalchemy.orm import Session

from ballbot_lab.core.results import EpisodeRow
from ballbot_lab.store._common import _chunks, _now
from ballbot_lab.store.models import Artifact, EpisodeBodyForce, FreefallEpisode, Metric


@dataclass(frozen=True)
class ArtifactRecord:
    """A file a run produced; ``path`` is relative to the run root."""

    run_id: str
    name: str
    path: str
    sha256: str
    size: int


def add_metrics(session: Session, run_id: str, rows: Iterable[tuple[str, int, float]]) -> None:
    """Store (key, step, value) scalars of a run in one executemany; NaN is kept as NaN."""
    # Explicit conversions: numpy scalars (int64, float32, bool_) cannot be bound by sqlite3.
    params = [
        {"run_id": run_id, "key": str(key), "step": int(step), "value": float(value)} for key, step, value in rows
    ]
    if params:
        session.execute(insert(Metric), params)


def get_metrics(session: Session, run_id: str, key: str | None = None) -> list[tuple[str, int, float]]:
    """(key, step, value) of a run, optionally of one key, ordered by key and step."""
    stmt = select(Metric.key, Metric.step, Metric.value).where(Metric.run_id == run_id)
    if key is not None:
        stmt = stmt.where(Metric.key == key)
    return [(k, int(step), float(value)) for k, step, value in session.execute(stmt.order_by(Metric.key, Metric.step))]


def delete_results_with_prefix(session: Session, run_id: str, prefixes: Sequence[str]) -> None:
    """Remove a run's metrics and artifacts whose key / name starts with one of `prefixes`
    (a re-evaluation replaces the evaluation rows and keeps the training curves)."""
    for prefix in prefixes:
        session.execute(delete(Metric).where(Metric.run_id == run_id, Metric.key.startswith(prefix, autoescape=True)))
        session.execute(
            delete(Artifact).where(Artifact.run_id == run_id, Artifact.name.startswith(prefix, autoescape=True))
        )


def metrics_of_runs(
    session: Session, run_ids: Sequence[str], prefix: str = ""
) -> dict[str, list[tuple[str, int, float]]]:
    """(key, step, value) rows of many runs at once, optionally only keys starting with `prefix`."""
    out: dict[str, list[tuple[str, int, float]]] = {r: [] for r in run_ids}
    for chunk in _chunks(list(run_ids)):
        stmt = select(Metric.run_id, Metric.key, Metric.step, Metric.value).where(Metric.run_id.in_(chunk))
        if prefix:
            stmt = stmt.where(Metric.key.startswith(prefix, autoescape=True))
        for run_id, key, step, value in session.execute(stmt.order_by(Metric.run_id, Metric.key, Metric.step)):
            out[run_id].append((key, int(step), float(value)))
    return out


def add_artifact(session: Session, run_id: str, name: str, path: str, sha256: str, size: int) -> None:
    """Record a file a run produced (``path`` relative to the run root)."""
    if len(sha256) != 64:
        raise ValueError(f"sha256 must be 64 hex digits, got {sha256!r}")
    session.execute(
        insert(Artifact).values(
            run_id=run_id,
            name=name,
            path=str(path),
            sha256=sha256.lower(),
            size=int(size),
            created_at=_now(),
        )
    )


def list_artifacts(session: Session, run_id: str) -> list[ArtifactRecord]:
    """The files a run produced, by name."""
    return [
        ArtifactRecord(run_id=run_id, name=name, path=path, sha256=sha256, size=int(size))
        for name, path, sha256, size in session.execute(
            select(Artifact.name, Artifact.path, Artifact.sha256, Artifact.size)
            .where(Artifact.run_id == run_id)
            .order_by(Artifact.name)
        )
    ]


def add_freefall_episodes(session: Session, run_id: str, episodes: Sequence[EpisodeRow]) -> None:
    """Store a run's free-fall episodes and their per-body peak forces, in two executemanys."""

    def opt(value: float | None) -> float | None:
        return None if value is None else float(value)

    episode_params = [
        {
            "run_id": run_id,
            "episode": int(e.episode),
            "seed": int(e.seed),
            "arms": str(e.arms),
            "duration": float(e.duration),
            "on_ground": bool(e.on_ground),
            "flagged": bool(e.flagged),
            "flag_reason": e.flag_reason,
            "max_force_norm": float(e.max_force_norm),
            "max_fz": float(e.max_fz),
            "max_fz_body": str(e.max_fz_body),
            "max_fz_body_id": int(e.max_fz_body_id),
            "max_fz_time": float(e.max_fz_time),
            "max_joint_yank": float(e.max_joint_yank),
            "max_momentum_change": float(e.max_momentum_change),
            "ball_max_fz": float(e.ball_max_fz),
            "impact_time": opt(e.impact_time),
        }
        for e in episodes
    ]
    body_params = [
        {"run_id": run_id, "episode": int(e.episode), "body": str(body), "max_fz": float(fz)}
        for e in episodes
        for body, fz in e.body_max_fz.items()
    ]
    if episode_params:
        session.execute(insert(FreefallEpisode), episode_params)
    if body_params:
        session.execute(insert(EpisodeBodyForce), body_params)


def freefall_episodes(session: Session, run_ids: Sequence[str]) -> dict[str, list[EpisodeRow]]:
    """Free-fall episodes of each run, by episode number; every requested id is a key."""
    result: dict[str, list[EpisodeRow]] = {run_id: [] for run_id in run_ids}
    ids = list(result)
    for chunk in _chunks(ids):
        bodies: dict[tuple[str, int], dict[str, float]] = {}
        for run_id, episode, body, fz in session.execute(
            select(
                EpisodeBodyForce.run_id,
                EpisodeBodyForce.episode,
                EpisodeBodyForce.body,
                EpisodeBodyForce.max_fz,
            )
            .where(EpisodeBodyForce.run_id.in_(chunk))
            .order_by(EpisodeBodyForce.body)
        ):
            bodies.setdefault((run_id, episode), {})[body] = fz
        for e in session.scalars(
            select(FreefallEpisode)
            .where(FreefallEpisode.run_id.in_(chunk))
            .order_by(FreefallEpisode.run_id, FreefallEpisode.episode)
            .execution_options(populate_existing=True)
        ):
            result[e.run_id].append(
                EpisodeRow(
                    episode=e.episode,
                    seed=e.seed,
                    arms=e.arms,
                    duration=e.duration,
                    on_ground=bool(e.on_ground),
                    flagged=bool(e.flagged),
                    flag_reason=e.flag_reason,
                    max_force_norm=e.max_force_norm,
                    max_fz=e.max_fz,
                    max_fz_body=e.max_fz_body,
                    max_fz_body_id=e.max_fz_body_id,
                    max_fz_time=e.max_fz_time,
                    max_joint_yank=e.max_joint_yank,
                    max_momentum_change=e.max_momentum_change,
                    ball_max_fz=e.ball_max_fz,
                    impact_time=e.impact_time,
                    body_max_fz=bodies.get((e.run_id, e.episode), {}),
                )
            )
    return result
