"""What a job hands back to the coordinator that stores it: metrics, episodes and files."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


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


@dataclass(frozen=True)
class JobResult:
    """What a finished job hands back to the coordinator."""

    metrics: list[tuple[str, int, float]] = field(default_factory=list)
    episodes: list[EpisodeRow] = field(default_factory=list)
    artifacts: list[Artifact] = field(default_factory=list)
    sim_steps: int = 0
