"""Simulation engines: N copies of one MjModel stepped together, behind one interface (`base.Simulator`).

- `mujoco`: `mujoco.batch.Batch`, C MuJoCo on a native thread pool, float64; the reference and the
  default (`engines/cpu.py`).
- `warp`: MuJoCo Warp on a CUDA GPU or Warp's CPU device, float32 (`engines/warp.py`, the `gpu`
  extra: `pip install -e '.[gpu]'`).

`make_simulator(model, n, engine)` builds either; the humanoid's fall task and free-fall engine step
through it and fold the same recorded sensor arrays into the damage statistics.
"""

from __future__ import annotations

import mujoco

from ballbot_lab.core.spec import ENGINES
from ballbot_lab.engines.base import EngineOverflow, Simulator, require, warp_device
from ballbot_lab.engines.cpu import BatchSimulator

__all__ = ["ENGINES", "EngineOverflow", "Simulator", "make_simulator"]


def make_simulator(model: mujoco.MjModel, n: int, engine: str = "mujoco", *, nthread: int = 0) -> Simulator:
    """`n` worlds of `model` on `engine` (`nthread`: C MuJoCo's threads, 0 = all CPUs)."""
    if engine == "mujoco":
        return BatchSimulator(model, n, nthread=nthread)
    if engine == "warp":
        require(engine)
        from ballbot_lab.engines.warp import WarpSimulator

        return WarpSimulator(model, n, device=warp_device())
    raise ValueError(f"unknown engine {engine!r}: choose one of {', '.join(ENGINES)}")
