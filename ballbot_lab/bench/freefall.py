"""Free-fall engine throughput against a bare `mujoco.batch.Batch` loop on the same model and states.

Both step the same robots from the same initial states for the same number of simulator steps; the
engine also records the damage sensors every step and folds them into episode statistics. Early
termination is switched off so that both do identical physics. The figure is the ratio of the two
steps/s, measured in one process, alternating, best of `repeats` each.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from mujoco import batch as mjbatch

from ballbot_lab.core.spec import SimSpec
from ballbot_lab.falls.freefall_job import initial_states
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid.engine import FallEngine
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.humanoid.spec import GroundRule

NEVER_SETTLE = GroundRule(trunk_height_m=1e-9, max_speed_mps=1e-9, settle_s=0.0)


@dataclass(frozen=True)
class BenchResult:
    nsim: int
    nthread: int
    steps: int
    sim_hz: float
    engine_steps_per_s: float
    bare_steps_per_s: float

    @property
    def ratio(self) -> float:
        return self.engine_steps_per_s / self.bare_steps_per_s


def bench_freefall(
    nsim: int = 64, sim_hz: float = 200.0, seconds: float = 2.0, nthread: int = 0, repeats: int = 3
) -> BenchResult:
    spec = FreeFallSpec(episodes=nsim, sim=SimSpec(sim_hz=sim_hz, control_hz=sim_hz, episode_s=seconds))
    spec = replace(spec, physics=replace(spec.physics, hz=sim_hz))
    fm = load_fall_model(spec.physics)
    qpos, qvel, ctrl = initial_states(spec, range(nsim))
    steps = spec.physics.max_steps(spec.sim)
    engine = FallEngine(fm, nsim, nthread=nthread)
    bare = mjbatch.Batch(fm.model, nsim, nthread=nthread)
    chunk = engine.chunk_steps
    best_engine = best_bare = 0.0
    for _ in range(repeats):
        engine.reset(qpos, qvel, ctrl)
        engine.steps_run = 0
        t0 = time.perf_counter()
        engine.run(steps, NEVER_SETTLE)
        best_engine = max(best_engine, engine.steps_run / (time.perf_counter() - t0))

        bare.reset()
        bare.bind("qpos")[:], bare.bind("qvel")[:], bare.bind("ctrl")[:] = qpos, qvel, ctrl
        bare.forward()
        t0 = time.perf_counter()
        done = 0
        while done < steps:
            k = min(chunk, steps - done)
            bare.step(nstep=k)
            done += k
        best_bare = max(best_bare, nsim * steps / (time.perf_counter() - t0))
    return BenchResult(nsim, bare.nthread, steps, sim_hz, best_engine, best_bare)
