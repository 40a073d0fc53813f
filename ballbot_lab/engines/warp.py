"""MuJoCo Warp as a `Simulator`: the same MjModel on a CUDA GPU or Warp's CPU device, in float32.

All worlds step together (MuJoCo Warp has no per-world step): a rollout of a subset `ids` steps
every world with a full control schedule and then puts back the state (qpos, qvel, act, ctrl,
warm start, time) of the worlds outside `ids`. One control step (its physics steps, the control
schedule written into `ctrl` before each and the records copied out after each) is a single
function of device copies and MuJoCo Warp kernels; on CUDA it is captured once per step count as a
graph and launched as one. Every array out is a torch float32 tensor on the engine's device: the
records are views of the rollout's device buffers, which the one damage accounting
(`humanoid.engine.fold_chunk`, in the array API) reads where they are.

Preallocated room: `nconmax` contacts and `njmax` constraint rows per world (sized for the robot on
a floor; BALLBOT_LAB_WARP_NCONMAX / BALLBOT_LAB_WARP_NJMAX override). MuJoCo Warp drops what does not
fit and sets a bit of `Data.overflow`; every rollout checks it and stops the run with the sizes
that were needed (`EngineOverflow`), never continuing with dropped contacts. The solver's iteration
limits (also bits of `overflow`) are not overflows: C MuJoCo runs on after them too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import mujoco
import numpy as np
import torch
from array_api_compat import torch as torch_xp

from ballbot_lab.engines.base import RECORD, EngineOverflow, quiet_warp

wp = quiet_warp()
import mujoco_warp as mjw  # noqa: E402  (after warp is told to be quiet)

STATE = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")
"""What a world's next step depends on: kept for the worlds a subset rollout leaves out."""
ROOM_LOST = int(mjw.OverflowType.ALL) & ~int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
"""`Data.overflow` bits that mean dropped contacts or constraints."""


def capacities(model: mujoco.MjModel) -> tuple[int, int]:
    """(nconmax, njmax) per world: four contacts per geom (a box on a plane makes four), four
    pyramid rows per contact (condim 3) plus two rows per joint for limits, unless overridden."""
    nconmax = max(64, 4 * model.ngeom)
    njmax = 4 * nconmax + 2 * model.njnt
    return (
        int(os.environ.get("BALLBOT_LAB_WARP_NCONMAX", nconmax)),
        int(os.environ.get("BALLBOT_LAB_WARP_NJMAX", njmax)),
    )


class WarpSimulator:
    """`Simulator` of `n` worlds on MuJoCo Warp (`device`: "cpu", "cuda" or "cuda:N")."""

    engine = "warp"
    xp = torch_xp
    dtype = torch.float32

    def __init__(self, model: mujoco.MjModel, n: int, *, device: str = "cpu"):
        self.model, self.n = model, n
        self.warp_device = wp.get_device(device)
        self.nconmax, self.njmax = capacities(model)
        self.torch_device = wp.device_to_torch(self.warp_device)
        self.device = torch.device(self.torch_device)
        # on CUDA, torch's copies and Warp's kernels go to one stream of their own, in order (and
        # graph capture needs a stream other than the legacy default one)
        self.torch_stream = torch.cuda.Stream(self.torch_device) if self.warp_device.is_cuda else None
        self.stream = wp.stream_from_torch(self.torch_stream) if self.torch_stream is not None else None
        with self._on_device():
            self.m = mjw.put_model(model)
            self.d = mjw.make_data(model, nworld=n, nconmax=self.nconmax, njmax=self.njmax)
        self._views: dict[str, torch.Tensor] = {}
        self._buffers: dict[tuple[int, tuple[str, ...]], tuple[Any, dict[str, Any]]] = {}
        self._graphs: dict[tuple[int, tuple[str, ...]], Any] = {}
        self.capture = self.warp_device.is_cuda

    @contextmanager
    def _on_device(self) -> Iterator[None]:
        with wp.ScopedDevice(self.warp_device):
            if self.torch_stream is None:
                yield
                return
            with torch.cuda.stream(self.torch_stream), wp.ScopedStream(self.stream):
                yield

    # ------------------------------------------------------------------ fields
    def view(self, field: str) -> torch.Tensor:
        """A zero-copy torch view of `Data.<field>` on the engine's device, (n, size) (`time`: (n,))."""
        if field not in self._views:
            self._views[field] = wp.to_torch(getattr(self.d, field))
        return self._views[field]

    def _ids(self, ids: Any) -> torch.Tensor:
        return torch.as_tensor(ids, dtype=torch.int64, device=self.device)

    def _everyone(self, idx: torch.Tensor) -> bool:
        return len(idx) == self.n and bool((idx == torch.arange(self.n, device=self.device)).all())

    def get(self, field: str, ids: Any) -> torch.Tensor:
        with self._on_device():
            return self.view(field)[self._ids(ids)]

    def set(self, field: str, ids: Any, values: Any) -> None:
        with self._on_device():
            view = self.view(field)
            view[self._ids(ids)] = torch.as_tensor(values, dtype=view.dtype, device=self.device)

    # ------------------------------------------------------------------ stepping
    def reset(self, ids: Any) -> None:
        with self._on_device():
            mask = torch.zeros(self.n, dtype=torch.bool, device=self.device)
            mask[self._ids(ids)] = True
            mjw.reset_data(self.m, self.d, reset=wp.from_torch(mask, dtype=wp.bool))

    def forward(self, ids: Any) -> None:
        """Every world's derived quantities (MuJoCo Warp computes all worlds; the others' state is
        unchanged by a forward pass)."""
        with self._on_device():
            mjw.forward(self.m, self.d)

    def rollout(
        self,
        steps: int,
        ids: Any,
        *,
        control: Any = None,
        record: tuple[str, ...] = RECORD,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, torch.Tensor]:
        """See `Simulator.rollout`; `out` is not used (the records stay in the device buffers)."""
        with self._on_device():
            return self._rollout(steps, self._ids(ids), control, record)

    def _rollout(self, steps: int, idx: torch.Tensor, control: Any, record: tuple[str, ...]) -> dict[str, torch.Tensor]:
        schedule, records = self._buffers_for(steps, record)
        sched = wp.to_torch(schedule)
        everyone = self._everyone(idx)
        if not everyone:
            left_out = torch.ones(self.n, dtype=torch.bool, device=self.device)
            left_out[idx] = False
            others = torch.nonzero(left_out)[:, 0]
        if control is None or not everyone:  # the worlds no control is given for hold theirs
            sched[:] = self.view("ctrl")[None]
        if control is not None:
            given = torch.as_tensor(control, dtype=torch.float32, device=self.device)
            if everyone:
                sched.copy_(given.transpose(0, 1))
            else:
                sched[:, idx] = given.transpose(0, 1)
        kept = {} if everyone else {f: self.view(f)[others].clone() for f in STATE}
        self._launch(steps, record, schedule, records)
        for f, values in kept.items():
            self.view(f)[others] = values
        self.check_overflow()
        # (steps, n, size) buffers as (len(ids), steps, size): a view for the whole batch
        buffers = {f: wp.to_torch(records[f]) for f in record}
        return {f: (buf if everyone else buf[:, idx]).transpose(0, 1) for f, buf in buffers.items()}

    def _buffers_for(self, steps: int, record: tuple[str, ...]) -> tuple[Any, dict[str, Any]]:
        key = (steps, record)
        if key not in self._buffers:
            schedule = wp.zeros((steps, self.n, self.model.nu), dtype=float)
            records = {f: wp.zeros((steps, *getattr(self.d, f).shape), dtype=float) for f in record}
            self._buffers[key] = (schedule, records)
        return self._buffers[key]

    def _control_step(self, steps: int, schedule: Any, records: dict[str, Any]) -> None:
        """`steps` physics steps: before each, the schedule's controls into `ctrl`; after each, the
        recorded fields into their buffers. Device copies and kernels only (capturable)."""
        n_ctrl = self.n * self.model.nu
        for j in range(steps):
            if n_ctrl:
                wp.copy(self.d.ctrl, schedule, src_offset=j * n_ctrl, count=n_ctrl)
            mjw.step(self.m, self.d)
            for f, buf in records.items():
                size = getattr(self.d, f).size
                wp.copy(buf, getattr(self.d, f), dest_offset=j * size, count=size)

    def _launch(self, steps: int, record: tuple[str, ...], schedule: Any, records: dict[str, Any]) -> None:
        if not self.capture:
            self._control_step(steps, schedule, records)
            return
        key = (steps, record)
        if key not in self._graphs:
            # this call's steps run eagerly (loading every kernel); a capture records, runs nothing
            self._control_step(steps, schedule, records)
            with wp.ScopedCapture(stream=self.stream) as capture:
                self._control_step(steps, schedule, records)
            self._graphs[key] = capture.graph
            return
        wp.capture_launch(self._graphs[key], stream=self.stream)

    # ------------------------------------------------------------------ health
    def check_overflow(self) -> None:
        """Raise `EngineOverflow`, naming the sizes needed, if any world lost contacts or constraints
        (called after every rollout: each control step of a training)."""
        flags = wp.to_torch(self.d.overflow).to("cpu").numpy()
        lost = int(np.bitwise_or.reduce(flags & ROOM_LOST)) if len(flags) else 0
        if not lost:
            return
        names = [f.name for f in mjw.OverflowType if f.name != "ALL" and f.value & lost and f.value]
        nefc = int(wp.to_torch(self.d.nefc).max())
        nacon = int(wp.to_torch(self.d.nacon)[0])
        raise EngineOverflow(
            f"MuJoCo Warp ran out of room ({', '.join(names)}): {nacon} contacts over {self.n} worlds "
            f"(room for {self.nconmax} per world) and up to {nefc} constraint rows in a world (room for "
            f"{self.njmax}); raise BALLBOT_LAB_WARP_NCONMAX / BALLBOT_LAB_WARP_NJMAX and run again"
        )

    def contacts_per_world(self) -> np.ndarray:
        """Contacts the last forward pass or step found in each world, (n,)."""
        with self._on_device():
            nacon = int(wp.to_torch(self.d.nacon)[0])
            worlds = wp.to_torch(self.d.contact.worldid)[:nacon].cpu().numpy()
        return np.bincount(worlds, minlength=self.n)

    def warnings(self, ids: Any) -> np.ndarray:
        """MuJoCo Warp keeps no warning counters: zeros (a failed simulation still shows as
        non-finite records, which the damage accounting flags)."""
        return np.zeros((len(ids), mujoco.mjtWarning.mjNWARNING.value))
