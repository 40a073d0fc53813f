"""Sphere-capsule contacts whose first friction direction is the capsule axis.

What it changes: once `install()` has run, every sphere-capsule contact MuJoCo makes in this
process has its first tangent, ``contact.frame[3:6]``, along the capsule's axis (column 2 of the
capsule's ``geom_xmat``, made orthogonal to the normal and normalised) and its second tangent,
``frame[6:9]``, equal to normal x first tangent. The normal, position, depth and every other field
of those contacts are MuJoCo's own, and contacts between any other pair of geom types are not
touched at all.

Why: stock MuJoCo (4.0.1) builds a sphere-capsule frame from world axes (the first tangent is
world y, or world z when the normal is near y, projected onto the contact plane), whatever the
capsule's orientation. Pair-level anisotropic friction, ``<pair friction="low high ...">``, acts
along those tangents (friction[0] along the first, friction[1] along the second), so it cannot
say "slides freely along the capsule, grips across it" - which is how we model an omniwheel's
rollers (capsules) on the ball (a sphere). With the first tangent on the capsule axis it can.

How: MuJoCo's narrowphase keeps a tangent that a collider writes into its `mjPreContact` when its
squared length is at least 0.25, making it orthogonal to the normal; otherwise it falls back to
world y/z (``mju_makeFrame``, called from ``mj_setContact`` in ``engine_collision_driver.c``).
The C extension `_aniso` wraps the stock collider in the global table ``mjCOLLISIONFUNC`` (entry
[mjGEOM_SPHERE][mjGEOM_CAPSULE]; MuJoCo orders each pair so the sphere is geom 1) and writes the
unit projected axis into that tangent. The table is a process global, so the wrapper runs in every
thread that collides: ``mj_step``, ``mujoco.rollout`` and ``mujoco.batch.Batch`` alike. Worker
processes have their own table and call `install()` themselves.

Who sees it: only sphere-capsule contacts, explicit pairs and dynamic ones alike. Isotropic
friction with elliptic cones is invariant to the rotation of the frame about the normal, so such
contacts behave as before up to rounding. Pyramidal cones (MuJoCo's default) approximate the cone
by facets aligned with the tangents, so isotropic contacts there feel the turned frame slightly
(the friction limit in a direction between the tangents changes).
"""

from __future__ import annotations

import ctypes
import functools
import importlib
import pathlib
from types import ModuleType

import mujoco

_REINSTALL = "reinstall the package with a C compiler: pip install -e ."
_LIBRARY_PATTERNS = ("libmujoco.so.*", "libmujoco.so", "libmujoco.*.dylib", "libmujoco.dylib", "mujoco.dll")


def install() -> None:
    """Put the axis-aligned sphere-capsule collider in MuJoCo's collision table.

    Idempotent: a second call is a no-op. The extension switches one function pointer while
    holding the GIL, so concurrent calls from Python threads cannot wrap the collider twice.
    Raises RuntimeError when the compiled extension is missing or was built against another
    MuJoCo version than the one imported.
    """
    shim = _extension()
    if shim.MUJOCO_HEADER_VERSION != mujoco.mj_version():
        raise RuntimeError(
            f"ballbot_lab.balance._aniso was compiled against MuJoCo headers version "
            f"{shim.MUJOCO_HEADER_VERSION}, but MuJoCo {mujoco.mj_version()} is loaded; {_REINSTALL}"
        )
    shim.install(_table_address())


def installed() -> bool:
    """Whether sphere-capsule contacts currently get the axis-aligned frame in this process."""
    try:
        shim = _extension()
    except RuntimeError:
        return False
    return bool(shim.installed(_table_address()))


def uninstall() -> None:
    """Put MuJoCo's own sphere-capsule collider back (a no-op when `install` has not run)."""
    try:
        shim = _extension()
    except RuntimeError:
        return
    shim.uninstall(_table_address())


def _extension() -> ModuleType:
    try:
        return importlib.import_module("ballbot_lab.balance._aniso")
    except ImportError as err:
        raise RuntimeError(f"the compiled module ballbot_lab.balance._aniso is missing ({err}); {_REINSTALL}") from err


@functools.cache
def _table_address() -> int:
    """Address of ``mjCOLLISIONFUNC`` in the libmujoco that ``import mujoco`` loaded."""
    # dlopen of a file that is already loaded returns that same library, not a second copy
    library = ctypes.CDLL(str(_library_path()))
    return ctypes.addressof(ctypes.c_void_p.in_dll(library, "mjCOLLISIONFUNC"))


def _library_path() -> pathlib.Path:
    folders = [pathlib.Path(folder) for folder in mujoco.__path__]
    for pattern in _LIBRARY_PATTERNS:
        for folder in folders:
            found = sorted(folder.glob(pattern))
            if found:
                return found[0]
    raise RuntimeError(
        f"no MuJoCo shared library ({', '.join(_LIBRARY_PATTERNS)}) in the mujoco package at "
        f"{', '.join(map(str, folders))}"
    )
