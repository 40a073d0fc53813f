"""What a job hands back to the coordinator that stores it: metrics, episodes and files."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class EpisodeRow:
    """Summary of one free-fall episode; ``body_max_fz`` maps body name to its peak Fz."""

    episode: int
    seed: int
    arms: str
    duration: float
    on_ground: bool
    flagged: bool
    flag_reason: str | None
    max_force_norm: float
    max_fz: float
    max_fz_body: str
    max_fz_body_id: int
    max_fz_time: float
    max_joint_yank: float
    max_momentum_change: float
    ball_max_fz: float
    impact_time: float | None
    body_max_fz: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Artifact:
    name: str
    path: Path
    sha256: str
    size: int

    @classmethod
    def of(cls, name: str, path: Path) -> Artifact:
        """The artifact `name` for the file at `path`, with its SHA-256 and size."""
        data = path.read_bytes()
        return cls(name, path, hashlib.sha256(data).hexdigest(), len(data))


@dataclass(frozen=True)
class JobResult:
    """What a finished job hands back to the coordinator."""

    metrics: list[tuple[str, int, float]] = field(default_factory=list)
    episodes: list[EpisodeRow] = field(default_factory=list)
    artifacts: list[Artifact] = field(default_factory=list)
    sim_steps: int = 0


@dataclass(frozen=True)
class ReplayRequest:
    """What `render` asks of a stored run: which episode, and for policy runs which test configuration
    and whether to draw the free fall instead. `artifacts` maps stored names to resolved files."""

    run_id: str
    status: str
    episode: int = 0
    test_arms: str | None = None
    free: bool = False
    artifacts: dict[str, Path] = field(default_factory=dict)


@dataclass(frozen=True)
class Replay:
    """A run's episode as states to draw: the model, qpos per frame and the time between frames."""

    model: Any
    qpos: Any
    frame_dt: float
    trunk_body: int | None = None


Stage = tuple[list[tuple[str, int, float]], list[Artifact]]
"""What one stage of a job (its training, its test) hands back: metric rows and files."""


def job_result(*stages: Callable[[], Stage] | None) -> JobResult:
    """The rows and files of a job's stages, run in order; a None stage is skipped (not trained, not
    evaluated)."""
    metrics: list[tuple[str, int, float]] = []
    artifacts: list[Artifact] = []
    for stage in stages:
        if stage is not None:
            rows, files = stage()
            metrics += rows
            artifacts += files
    return JobResult(metrics=metrics, artifacts=artifacts)
