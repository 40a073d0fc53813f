"""Builds the C extensions; everything else is in pyproject.toml.

ballbot_lab.humanoid._fold (the damage accounting's one pass over a chunk) is plain C.
ballbot_lab.balance._aniso includes only MuJoCo's headers, which the mujoco wheel ships in
``mujoco/include`` (pyproject.toml's [build-system] requires mujoco for that); it does not link
against libmujoco, whose collision table it receives at run time (ballbot_lab/balance/aniso.py).
"""

from __future__ import annotations

import importlib.util
import pathlib

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


def mujoco_include_dir() -> str:
    """The folder holding ``mujoco/mujoco.h`` in the installed mujoco package (not imported)."""
    spec = importlib.util.find_spec("mujoco")
    folders = [pathlib.Path(folder) for folder in (spec.submodule_search_locations or [])] if spec else []
    for folder in folders:
        include = folder / "include"
        if (include / "mujoco" / "mujoco.h").is_file():
            return str(include)
    where = ", ".join(map(str, folders)) or "no mujoco package on sys.path"
    raise RuntimeError(
        "building ballbot_lab.balance._aniso needs MuJoCo's C headers (mujoco/include/mujoco/mujoco.h "
        f"from the mujoco wheel) but found none ({where}); install mujoco>=4.0.1,<4.1 in the build "
        "environment (pip does so from [build-system] requires unless --no-build-isolation is given)"
    )


class BuildExtWithMujoco(build_ext):
    """Finds the MuJoCo headers only when compiling, so metadata and sdists build without them."""

    def build_extensions(self) -> None:
        include = mujoco_include_dir()
        for extension in self.extensions:
            extension.include_dirs.append(include)
        super().build_extensions()


setup(
    ext_modules=[
        Extension("ballbot_lab.balance._aniso", sources=["ballbot_lab/balance/_aniso.c"]),
        Extension("ballbot_lab.humanoid._fold", sources=["ballbot_lab/humanoid/_fold.c"]),
    ],
    cmdclass={"build_ext": BuildExtWithMujoco},
)
