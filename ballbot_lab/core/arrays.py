"""One implementation of the array code for numpy and torch (the Python array API standard).

The damage accounting, the fall task's observation, reward and resets are written once against an
array namespace `xp` (array-api-compat's wrappers of numpy and torch): on the C MuJoCo engine they
run on numpy float64 arrays, on the MuJoCo Warp engine on torch float32 tensors that stay on the
engine's device. The few operations the standard lacks are here, one per namespace.
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np
from array_api_compat import numpy as numpy_xp

__all__ = ["cummax", "device_of", "host", "is_numpy", "namespace", "nan_to_num", "numpy_xp"]


def namespace(*arrays: Any) -> Any:
    """The array-api-compat namespace of `arrays` (numpy's or torch's)."""
    return array_api_compat.array_namespace(*arrays)


def device_of(x: Any) -> Any:
    """The device `x` lives on ("cpu" for numpy), for the `device=` of new arrays beside it."""
    return array_api_compat.device(x)


def is_numpy(xp: Any) -> bool:
    return array_api_compat.is_numpy_namespace(xp)


def host(x: Any) -> np.ndarray:
    """`x` as a numpy array on the host: a numpy array as it is (no copy), a tensor copied off its
    device, floating values in float64 (what the stored results and the C passes read)."""
    if isinstance(x, np.ndarray):
        return x
    if array_api_compat.is_torch_array(x):
        x = x.detach().cpu()
        return (x.double() if x.is_floating_point() else x).numpy()
    return np.asarray(x)


def nan_to_num(x: Any) -> Any:
    """NaN to 0, +-inf to the largest finite values (numpy's and torch's `nan_to_num`)."""
    if isinstance(x, np.ndarray):
        return np.nan_to_num(x)
    return x.nan_to_num()


def cummax(x: Any, axis: int) -> Any:
    """The running maximum along `axis`."""
    if isinstance(x, np.ndarray):
        return np.maximum.accumulate(x, axis=axis)
    return x.cummax(dim=axis).values
