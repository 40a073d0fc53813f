"""What a worker does with a run: pick the job for its kind (`experiments.py`) and run it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ballbot_lab.core.results import JobResult
from ballbot_lab.experiments import experiment


def execute(spec: Any, run_dir: Path, nthread: int) -> JobResult:
    """Run one spec's job in this process (a worker of an executor, or the CLI itself)."""
    run = experiment(spec.kind).run
    if run is None:
        raise ValueError(f"{spec.kind} runs are not jobs")
    return run(spec, run_dir, nthread=nthread)
