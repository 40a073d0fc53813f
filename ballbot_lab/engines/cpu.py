"""The reference engine: C MuJoCo's `mujoco.batch.Batch`, float64, on a native thread pool."""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from ballbot_lab.core.arrays import numpy_xp
from ballbot_lab.engines.base import RECORD


class BatchSimulator:
    """`Simulator` over one `Batch`: fields are read and written through its bound views, numpy
    float64 arrays on the host."""

    engine = "mujoco"
    xp = numpy_xp
    device = "cpu"
    dtype = np.float64

    def __init__(self, model: mujoco.MjModel, n: int, *, nthread: int = 0):
        self.model, self.n = model, n
        self.batch = mjbatch.Batch(model, n, nthread=nthread)
        self._views: dict[str, np.ndarray] = {}

    def _view(self, field: str) -> np.ndarray:
        if field not in self._views:
            self._views[field] = self.batch.bind(field)
        return self._views[field]

    def reset(self, ids: np.ndarray) -> None:
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)

    def get(self, field: str, ids: np.ndarray) -> np.ndarray:
        return self._view(field)[ids]

    def set(self, field: str, ids: np.ndarray, values: np.ndarray) -> None:
        self._view(field)[ids] = values

    def forward(self, ids: np.ndarray) -> None:
        self.batch.forward(ids)

    def rollout(
        self,
        steps: int,
        ids: np.ndarray,
        *,
        control: np.ndarray | None = None,
        record: tuple[str, ...] = RECORD,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        kwargs = {} if out is None else {"out": out}
        if control is None:
            return self.batch.rollout(steps, record=record, ids=ids, **kwargs)
        return self.batch.rollout(steps, control=control, record=record, ids=ids, **kwargs)

    def warnings(self, ids: np.ndarray) -> np.ndarray:
        return self.batch.warning[ids, :, 1]
