"""The shipped calibration: the values of the model's unknowns that the default specs use.

`ballbot_lab/assets/calibration.toml` holds the floor-contact softness (physics section) and the
fall-start distribution (init section) as fitted by `ballbot-lab calibrate --to thesis` to the
thesis' Free Fall rows (docs/model.md). Reading it is lazy (first use, cached), so importing the
package reads no file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from typing import Any

FILE_NAME = "calibration.toml"
PHYSICS_KEYS = ("contact_timeconst", "contact_dampratio")
INIT_KEYS = (
    "tilt_min_deg",
    "tilt_max_deg",
    "heading_min_deg",
    "heading_max_deg",
    "bent_shoulder_deg",
    "bent_elbow_deg",
)


@dataclass(frozen=True)
class ShippedCalibration:
    """The calibrated values, by the spec field they set."""

    name: str
    physics: dict[str, float]
    init: dict[str, float]


def shipped_path() -> Path:
    return Path(str(files("ballbot_lab") / "assets" / FILE_NAME))


@lru_cache(maxsize=1)
def shipped() -> ShippedCalibration:
    """The calibration inside the installed package."""
    return read(shipped_path())


def read(path: Path) -> ShippedCalibration:
    data = tomllib.loads(path.read_text())
    return ShippedCalibration(
        name=str(data["name"]),
        physics={k: float(data["physics"][k]) for k in PHYSICS_KEYS},
        init={k: float(data["init"][k]) for k in INIT_KEYS},
    )


def render(
    name: str, target: str, physics: dict[str, float], init: dict[str, float], header: list[str], extra: dict[str, Any]
) -> str:
    """The TOML text of a calibration file (header lines become comments)."""
    lines = [f"# {h}" for h in header]
    lines += [f'name = "{name}"', f'target = "{target}"']
    lines += [f"{k} = {_value(v)}" for k, v in extra.items()]
    lines += ["", "[physics]"] + [f"{k} = {physics[k]!r}" for k in PHYSICS_KEYS]
    lines += ["", "[init]"] + [f"{k} = {init[k]!r}" for k in INIT_KEYS]
    return "\n".join(lines) + "\n"


def _value(v: Any) -> str:
    return f'"{v}"' if isinstance(v, str) else repr(v)


def default_physics(key: str) -> Any:
    """A dataclass default factory for one physics field."""
    return lambda: shipped().physics[key]


def default_init(key: str) -> Any:
    """A dataclass default factory for one fall-start field."""
    return lambda: shipped().init[key]
