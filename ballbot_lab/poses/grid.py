"""The chapter 4 pose grid (thesis section 4.3.3) and the joint intervals around its values.

Four joints of each arm vary (shoulder sagittal, frontal, transversal and the elbow), 5 values each
over the joint's range: 5^4 = 625 poses. The arms are symmetric: the right arm's joint axes are the
left ones mirrored (docs/model.md), so the same values on both arms give the mirrored pose. The
wrists stay at 0.

Around each grid value lies its interval, bounded by the midpoints to the neighbouring values and,
at the first and last value, by the range ends (section 4.3.4). Training samples inside the
intervals (`sample_pose`) and `pose_of` maps any arm pose back to the grid pose whose intervals
contain it, the query the clusters are looked up with.

Two readings of "divided the range of motion into 5 equally spaced intervals" (`GRIDS`):

- `centres` (the default): the range cut into 5 equal intervals, each represented by its centre.
  The midpoints between neighbouring centres are then exactly the interval edges, so the
  section 4.3.4 rule gives back the 5 equal intervals; no grid value lies on a joint limit.
- `ends` (the legacy reading, of datasets and runs stored before the grid had a name): 5 equally
  spaced values with both range ends included. Its end intervals are half as wide as the inner
  ones, and 1 - 0.6^4 = 87 % of the 625 poses have at least one joint at its limit.

Every function whose result depends on the values takes the grid by name; there is no default, so
that no caller mixes a dataset of one grid with poses of the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.humanoid import constants as C

GRIDS: tuple[str, ...] = ("centres", "ends")
"""The grid readings: interval centres (the default) or equally spaced values with both range ends
(legacy); see the module docstring."""

GRID_SUFFIXES: tuple[str, ...] = ("shoulder_sagittal", "shoulder_frontal", "shoulder_transversal", "elbow")
"""The joints that vary, in grid-index order (the order of `Pose.indices` and `Pose.values`)."""
GRID_VALUES = 5
"""Values per joint."""
N_POSES = GRID_VALUES ** len(GRID_SUFFIXES)
"""625."""
ARM_DOF = len(C.ARM_JOINTS) // len(C.ARM_SIDES)
"""Joints per arm (7): a 14-vector holds the left arm in [0, 7) and the right arm in [7, 14)."""
_SLOTS = np.array([C.ARM_JOINTS.index(f"left_{s}") for s in GRID_SUFFIXES])
"""Positions of the grid joints in one arm's 7 values (0, 1, 2, 3)."""


@dataclass(frozen=True)
class Pose:
    """One grid pose: its id, which of the 5 values each grid joint takes, and those values."""

    id: int
    """0..624, the lexicographic rank of `indices` (the first joint varies slowest)."""
    grid: str
    """The grid reading the values come from (`GRIDS`)."""
    indices: tuple[int, int, int, int]
    """Grid index 0..4 of shoulder sagittal, frontal, transversal and elbow."""
    values: tuple[float, float, float, float]
    """The joint angles, rad, same order."""

    def qpos14(self) -> np.ndarray:
        """The 14 arm angles in `constants.ARM_JOINTS` order: both arms alike, wrists at 0."""
        return both_arms(np.asarray(self.values, float))


@lru_cache(maxsize=1)
def joint_ranges() -> np.ndarray:
    """(4, 2) range of each grid joint, rad, from the compiled model (both arms share them)."""
    model = mujoco.MjModel.from_xml_path(str(C.model_path()))
    left = np.array([model.joint(f"left_{s}").range for s in GRID_SUFFIXES])
    right = np.array([model.joint(f"right_{s}").range for s in GRID_SUFFIXES])
    if not np.allclose(left, right):
        raise ValueError(f"left and right arm ranges differ: {left.tolist()} vs {right.tolist()}")
    return left


def check_grid(grid: str, where: str = "grid") -> None:
    """UserError unless `grid` names a grid reading (`GRIDS`)."""
    if grid not in GRIDS:
        raise UserError(f"{where} = {grid!r}: choose one of {', '.join(GRIDS)}{closest(grid, GRIDS)}")


def grid_values(grid: str) -> np.ndarray:
    """(4, 5) the grid values of each joint: the centres of 5 equal intervals over its range
    (`centres`), or 5 equally spaced values with both range ends (`ends`)."""
    check_grid(grid)
    r = joint_ranges()
    if grid == "ends":
        return np.linspace(r[:, 0], r[:, 1], GRID_VALUES, axis=1)
    width = (r[:, 1] - r[:, 0]) / GRID_VALUES
    return r[:, :1] + (np.arange(GRID_VALUES) + 0.5) * width[:, None]


def interval_bounds(grid: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (4, 5): the interval of each grid value, bounded by the midpoints to its
    neighbours and the range ends (equal widths on the `centres` grid, half-width ends on `ends`)."""
    v = grid_values(grid)
    mid = (v[:, :-1] + v[:, 1:]) / 2
    r = joint_ranges()
    return np.concatenate([r[:, :1], mid], axis=1), np.concatenate([mid, r[:, 1:]], axis=1)


def pose_id(indices: tuple[int, ...] | np.ndarray) -> int | np.ndarray:
    """Id of the grid indices (..., 4): their lexicographic rank."""
    idx = np.asarray(indices)
    out = np.ravel_multi_index(tuple(np.moveaxis(idx, -1, 0)), (GRID_VALUES,) * len(GRID_SUFFIXES))
    return int(out) if np.ndim(out) == 0 else out


def pose_grid(grid: str) -> list[Pose]:
    """The 625 poses of `grid`, by id."""
    return [get_pose(i, grid) for i in range(N_POSES)]


def get_pose(pose: Pose | int, grid: str) -> Pose:
    """The pose with this id on `grid` (a Pose of that grid passes through); UserError outside
    0..624, ValueError for a Pose of another grid."""
    if isinstance(pose, Pose):
        if pose.grid != grid:
            raise ValueError(f"pose {pose.id} is of the {pose.grid!r} grid, not {grid!r}")
        return pose
    if not 0 <= int(pose) < N_POSES:
        raise UserError(f"pose id {pose} is not a grid pose: ids are 0..{N_POSES - 1}")
    idx = np.unravel_index(int(pose), (GRID_VALUES,) * len(GRID_SUFFIXES))
    v = grid_values(grid)
    return Pose(
        id=int(pose),
        grid=grid,
        # tuple() of a generator has no length for mypy; both are 4 long (GRID_SUFFIXES)
        indices=tuple(int(k) for k in idx),  # type: ignore[arg-type]
        values=tuple(float(v[j, k]) for j, k in enumerate(idx)),  # type: ignore[arg-type]
    )


def sample_poses(rng: np.random.Generator, pose_ids: np.ndarray, grid: str) -> np.ndarray:
    """(n, 14) arm angles: each pose of `grid` plus uniform noise that keeps every grid joint inside
    its interval; the same draw on both arms (symmetric), wrists at 0."""
    ids = np.asarray(pose_ids, int).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= N_POSES):
        raise UserError(f"pose ids must be 0..{N_POSES - 1}, got {ids.min()}..{ids.max()}")
    idx = np.stack(np.unravel_index(ids, (GRID_VALUES,) * len(GRID_SUFFIXES)), axis=1)
    low, high = interval_bounds(grid)
    joints = np.arange(len(GRID_SUFFIXES))
    lo, hi = low[joints, idx], high[joints, idx]
    # uniform() may round up to `high`, which belongs to the next interval (pose_of is half-open)
    top = np.where(idx == GRID_VALUES - 1, hi, np.nextafter(hi, lo))
    values = np.minimum(rng.uniform(lo, hi), top)
    return both_arms(values)


def sample_pose(rng: np.random.Generator, pose: Pose | int, grid: str) -> np.ndarray:
    """The 14 arm angles of one noisy draw around `pose` of `grid` (see `sample_poses`)."""
    return sample_poses(rng, np.array([get_pose(pose, grid).id]), grid)[0]


def pose_of(angles14: np.ndarray, grid: str) -> int | np.ndarray:
    """The pose of `grid` whose intervals contain the left arm's grid joints: (14,) -> id,
    (n, 14) -> ids.

    Intervals are half-open, [low, high), except that values beyond the range fall into the end
    intervals. Only the left arm is read: the grid poses are symmetric, and so are `sample_poses`.
    """
    a = np.asarray(angles14, float)
    if a.shape[-1] != len(C.ARM_JOINTS):
        raise ValueError(f"expected {len(C.ARM_JOINTS)} arm angles in the last axis, got shape {a.shape}")
    low, _ = interval_bounds(grid)
    left = a[..., _SLOTS]
    idx = np.stack(
        [np.searchsorted(low[j, 1:], left[..., j], side="right") for j in range(len(GRID_SUFFIXES))], axis=-1
    )
    return pose_id(idx)


def both_arms(values: np.ndarray) -> np.ndarray:
    """(..., 4) grid-joint values -> (..., 14) both arms, the same values in each arm's slots."""
    values = np.asarray(values, float)
    out = np.zeros(values.shape[:-1] + (len(C.ARM_JOINTS),))
    out[..., _SLOTS] = values
    out[..., ARM_DOF + _SLOTS] = values
    return out
