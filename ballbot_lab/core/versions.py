"""The versions of what produced a result: the package, the simulator, the learning stack, the code."""

from __future__ import annotations

import functools
import importlib.metadata
import subprocess
from pathlib import Path


@functools.cache
def versions() -> dict[str, str | None]:
    """Versions of what produced a result: the package, the simulator, the learning stack, the code."""
    out: dict[str, str | None] = {}
    for dist in ("ballbot-lab", "mujoco", "torch", "rsl-rl-lib", "numpy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    out["git_commit"] = _git_commit()
    return out


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if proc.returncode != 0:
        return None
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True, timeout=5
    ).stdout.strip()
    return proc.stdout.strip() + ("-dirty" if dirty else "")
