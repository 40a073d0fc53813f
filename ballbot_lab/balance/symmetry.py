"""The three-wheel models' three-fold symmetry, and a policy averaged over it (`eval.symmetry = "c3"`, ours).

The wheel paradigms (`C3_PARADIGMS`) put their three wheels 120 deg apart about the trunk's z
axis, each the previous one turned by +120 deg (`balance_<paradigm>.xml`), on a round trunk and
ball: turning the whole robot's state by +120 deg about the trunk's z axis turns every trunk-frame
vector of the observation by the same rotation `ROTATION` and moves each wheel's quantities to the
next wheel (wheel k's to wheel k + 1). `rotate_observation` does that to an observation (layout in
`balance/task.py`); an action turns the same way (`rotate_action`). The drive kinematics obey it:
`ball_rate_to_actions(bm) @ ROTATION == PERMUTATION @ ball_rate_to_actions(bm)`
(tests/test_balance_symmetry.py).

A controller that respects the symmetry answers a turned state with the turned action. A trained
MLP need not: the capsule policies came out of training with a steady drive along a trunk-fixed
direction, the same from every start, that rolled them away at 0.04-0.06 m/s (docs/balance.md,
"Balancing in place"). `symmetrised` averages a policy over the three turns,
pi_c3(o) = 1/3 sum_k R^-k pi(R^k o), which is symmetric by construction: at the upright rest state
its three wheel commands are equal (a yaw command, not a drive), whatever constant the MLP adds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ballbot_lab.balance.spec import C3_PARADIGMS
from ballbot_lab.balance.task import OBS_SLICES

__all__ = ["C3_PARADIGMS", "PERMUTATION", "ROTATION", "rotate_action", "rotate_observation", "symmetrised"]

_C, _S = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
ROTATION = np.array([[_C, -_S, 0.0], [_S, _C, 0.0], [0.0, 0.0, 1.0]])
"""+120 deg about the trunk's z axis."""
PERMUTATION = np.roll(np.eye(3), 1, axis=0)
"""(PERMUTATION @ a)[k + 1] = a[k]: wheel k's quantity moved to wheel k + 1 (indices mod 3)."""

_VECTORS = ("gravity", "trunk_velocity", "trunk_angular_velocity", "commands")
"""Trunk-frame 3-vectors of the observation (the commands' vx, vy turn with it; the yaw rate is a
z component and stays)."""
_PER_WHEEL = ("actuator_velocity", "prev_action")


def rotate_observation(obs: np.ndarray, k: int = 1) -> np.ndarray:
    """(n, 18) observations of the states turned by k x 120 deg (k may be negative)."""
    out = np.array(obs, dtype=float, copy=True)
    rot = np.linalg.matrix_power(ROTATION, k % 3)
    for name in _VECTORS:
        out[:, OBS_SLICES[name]] = out[:, OBS_SLICES[name]] @ rot.T
    for name in _PER_WHEEL:
        out[:, OBS_SLICES[name]] = np.roll(out[:, OBS_SLICES[name]], k, axis=1)
    return out


def rotate_action(action: np.ndarray, k: int = 1) -> np.ndarray:
    """(n, 3) wheel actions turned by k x 120 deg: wheel j's command moved to wheel j + k."""
    return np.roll(np.asarray(action, dtype=float), k, axis=1)


def symmetrised(policy: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """pi_c3(o) = 1/3 sum_k rotate_action(pi(rotate_observation(o, k)), -k), k = 0, 1, 2: the
    policy averaged over the three turns (obs (n, 18) -> actions (n, 3))."""

    def averaged(obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=float))
        turned = [rotate_action(policy(rotate_observation(obs, k)), -k) for k in range(3)]
        return np.mean(np.stack(turned), axis=0)

    return averaged
