"""The engine interface the humanoid's tasks step through, and the choice of engine and device.

A `Simulator` holds `n` copies ("worlds") of one MjModel. Robots are addressed by index arrays
`ids`; every array out is one of len(ids) rows in the engine's array namespace `xp` on its
`device`: numpy float64 on the host for C MuJoCo, torch float32 tensors on the GPU (or Warp's CPU
device) for MuJoCo Warp, so that nothing leaves the device between control steps. The damage
accounting (`humanoid.engine.fold_chunk`) and the tasks' observation and reward code are written
once against `xp` (`core/arrays.py`), one implementation for both engines. Arrays in (`ids`,
`set`'s values, `rollout`'s control) may be numpy or of `xp`.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any, Protocol

import mujoco
import numpy as np

from ballbot_lab.core.errors import UserError

DEVICE_ENV = "BALLBOT_LAB_DEVICE"
"""Where the warp engine runs: `cpu`, `cuda` or `cuda:N` (the commands' `--device` sets it);
by default the first CUDA device when Warp sees one, else Warp's CPU device."""

RECORD = ("sensordata", "actuator_force")
"""What a fall records after every physics step: the damage sensors and the joint torques."""


class EngineOverflow(RuntimeError):
    """The warp engine dropped contacts or constraints because its preallocated room ran out."""


class Simulator(Protocol):
    """`n` worlds of `model`, stepped together."""

    engine: str
    n: int
    model: mujoco.MjModel

    @property
    def xp(self) -> Any:
        """The array-api-compat namespace of the arrays it returns (numpy or torch)."""

    @property
    def device(self) -> Any:
        """Where they live ("cpu", or a torch device)."""

    @property
    def dtype(self) -> Any:
        """Their floating type: float64 (C MuJoCo) or float32 (MuJoCo Warp)."""

    def reset(self, ids: np.ndarray) -> None:
        """Worlds `ids` back to the model's defaults (qpos0, zero velocities, controls and time)."""

    def get(self, field: str, ids: Any) -> Any:
        """A copy of `field` ("qpos", "qvel", "ctrl", "sensordata", ...) of worlds `ids`, (len(ids), size)."""
        ...

    def set(self, field: str, ids: Any, values: Any) -> None:
        """Write `field` ("qpos", "qvel", "ctrl") of worlds `ids`."""

    def forward(self, ids: np.ndarray) -> None:
        """Recompute the derived quantities (kinematics, contacts, sensors) of worlds `ids`."""

    def rollout(
        self,
        steps: int,
        ids: Any,
        *,
        control: Any = None,
        record: tuple[str, ...] = RECORD,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, Any]:
        """Step worlds `ids` `steps` times, with `control` (len(ids), steps, nu) applied at each step
        (else the controls held), and return each `record` field after every step, (len(ids), steps,
        size). Worlds outside `ids` keep their state. `out`: host arrays to record into (C MuJoCo;
        MuJoCo Warp records into its own device buffers and returns views of them, which its next
        rollout of as many steps overwrites)."""
        ...

    def warnings(self, ids: Any) -> np.ndarray:
        """MuJoCo's warning counters of worlds `ids`, (len(ids), mjNWARNING), on the host; a count
        that grows during a step flags the robot's episode."""
        ...


def start(sim: Simulator, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
    """Every world of `sim` reset and started from the given (n, ...) states and controls, its
    derived quantities computed; returns the world ids."""
    ids = np.arange(sim.n)
    sim.reset(ids)
    for field, values in (("qpos", qpos), ("qvel", qvel), ("ctrl", ctrl)):
        sim.set(field, ids, values)
    sim.forward(ids)
    return ids


def c_forward(
    model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """C MuJoCo's forward pass from each given state, one fresh MjData each: (sensordata (n,
    nsensordata), contacts (n,)), the reference the warp engine is compared with."""
    d = mujoco.MjData(model)
    sensors, ncon = [], []
    for q, v, c in zip(qpos, qvel, ctrl):
        mujoco.mj_resetData(model, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, v, c
        mujoco.mj_forward(model, d)
        sensors.append(d.sensordata.copy())
        ncon.append(d.ncon)
    return np.array(sensors), np.array(ncon)


def require(engine: str) -> None:
    """Refuse (exit 2) an engine whose packages are not installed, before any work starts."""
    if engine == "warp" and not all(importlib.util.find_spec(p) for p in ("warp", "mujoco_warp")):
        raise UserError(
            "sim.engine = 'warp' needs MuJoCo Warp, which is not installed: pip install -e '.[gpu]' "
            "(mujoco-warp and warp-lang; a CUDA build of torch is yours to install)"
        )


def check_device(device: str) -> str:
    """`--device` / BALLBOT_LAB_DEVICE must be cpu, cuda or cuda:N."""
    name, _, index = device.partition(":")
    if name not in ("cpu", "cuda") or (index and (name == "cpu" or not index.isdigit())):
        raise UserError(f"device {device!r}: choose cpu, cuda or cuda:N")
    return device


def warp_device() -> str:
    """The warp engine's device: BALLBOT_LAB_DEVICE, else the first CUDA device Warp sees, else cpu."""
    chosen = os.environ.get(DEVICE_ENV)
    if chosen:
        return check_device(chosen)
    return "cuda:0" if quiet_warp().get_cuda_device_count() > 0 else "cpu"


def quiet_warp() -> Any:
    """The `warp` module, told to print warnings only: no greeting, and no "Module ... load on
    device" line for each kernel at its first use in every process."""
    import warp as wp

    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    return wp


def learner_device(engine: str) -> str:
    """Where PPO learns: beside the simulation on a CUDA device, else on the CPU."""
    if engine != "warp":
        return "cpu"
    device = warp_device()
    return device if device.startswith("cuda") else "cpu"
