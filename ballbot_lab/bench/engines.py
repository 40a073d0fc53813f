"""The engines side by side: physics throughput of the same free falls, and how far MuJoCo Warp's
float32 readings lie from C MuJoCo's float64 ones from the same states.

Throughput: `FallEngine` (rollout plus the damage fold) stepping the same robots from the same starts
for the same physics steps, early termination off, on C MuJoCo (`mujoco.batch`, all CPUs) and on
MuJoCo Warp on each device present (Warp's CPU device; CUDA where Warp sees one). Agreement: C
MuJoCo falls are recorded; from the states just before each fall's largest contact force, both
engines compute a forward pass, and the sensors (contact force per body, centre-of-mass
accelerations, the trunk's position and velocity) and the contact counts are compared.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from ballbot_lab.bench.freefall import NEVER_SETTLE
from ballbot_lab.core.arrays import host
from ballbot_lab.core.spec import SimSpec
from ballbot_lab.engines import make_simulator
from ballbot_lab.engines.base import DEVICE_ENV, c_forward, quiet_warp, start
from ballbot_lab.falls.freefall_job import initial_states
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid.engine import FallEngine
from ballbot_lab.humanoid.model import FallModel, load_fall_model


@dataclass(frozen=True)
class EngineSpeed:
    engine: str
    device: str
    robots: int
    steps: int
    steps_per_s: float
    """Physics steps per second, all robots together (best of the repetitions)."""


@dataclass(frozen=True)
class Agreement:
    quantity: str
    max_abs: float
    max_ref: float
    unit: str

    @property
    def relative(self) -> float:
        return self.max_abs / self.max_ref if self.max_ref else 0.0


def warp_devices() -> list[str]:
    """Warp's devices here: its CPU device, and the first CUDA device where there is one."""
    return ["cpu"] + (["cuda:0"] if quiet_warp().get_cuda_device_count() > 0 else [])


def speed(engine: str, device: str, robots: int, steps: int, repeats: int = 2) -> EngineSpeed:
    """Physics steps/s of `robots` free falls of `steps` steps on `engine` (`device` for warp)."""
    os.environ[DEVICE_ENV] = device
    spec = FreeFallSpec(episodes=robots, sim=SimSpec(engine=engine))
    fm = load_fall_model(spec.physics)
    qpos, qvel, ctrl = initial_states(spec, range(robots))
    falls = FallEngine(fm, robots, engine=engine)
    best = 0.0
    for _ in range(repeats + (engine == "warp")):  # warp's first pass compiles or loads its kernels
        falls.reset(qpos, qvel, ctrl)
        falls.steps_run = 0
        t0 = time.perf_counter()
        falls.run(steps, NEVER_SETTLE)
        best = max(best, falls.steps_run / (time.perf_counter() - t0))
    return EngineSpeed(engine, device if engine == "warp" else "cpu (all cores)", robots, steps, best)


def impact_states(fm: FallModel, falls: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, qvel, ctrl) of `falls` C MuJoCo falls just before each one's largest contact force."""
    spec = FreeFallSpec(episodes=falls, seed=seed)
    qpos, qvel, ctrl = initial_states(spec, range(falls))
    sim = make_simulator(fm.model, falls, "mujoco")
    ids = start(sim, qpos, qvel, ctrl)
    steps = spec.physics.max_steps(spec.sim)
    rec = sim.rollout(steps, ids, record=("qpos", "qvel", "sensordata"))
    force = rec["sensordata"][:, :, fm.force_slice].reshape(falls, steps, fm.nbody, 3)
    peak = np.maximum(np.linalg.norm(force, axis=3).max(axis=2).argmax(axis=1), 1) - 1
    return rec["qpos"][ids, peak], rec["qvel"][ids, peak], ctrl


def agreement(device: str, falls: int = 16) -> tuple[list[Agreement], bool]:
    """Max abs differences of the warp engine's sensor readings from C MuJoCo's, from the same
    impact states, and whether the contact counts are equal in every world."""
    from ballbot_lab.engines.warp import WarpSimulator

    fm = load_fall_model(FreeFallSpec().physics)
    m = fm.model
    qpos, qvel, ctrl = impact_states(fm, falls)
    want, ncon = c_forward(m, qpos, qvel, ctrl)
    sim = WarpSimulator(m, falls, device=device)
    ids = start(sim, qpos, qvel, ctrl)
    got = host(sim.get("sensordata", ids))
    rows = []
    for name, part, unit in (
        ("contact force per body", fm.force_slice, "N"),
        ("centre-of-mass acceleration", fm.acc_slice, "m/s^2"),
        ("trunk position", fm.trunk_pos_slice, "m"),
        ("trunk velocity", fm.trunk_vel_slice, "m/s"),
    ):
        diff = float(np.abs(got[:, part] - want[:, part]).max())
        rows.append(Agreement(name, diff, float(np.abs(want[:, part]).max()), unit))
    return rows, sim.contacts_per_world().tolist() == list(ncon)
