"""The registry of run kinds: kind name -> spec class, and what reads a spec of any kind.

The spec classes live in their chapter's module (`spec.py` for chapters 3 and 4, `balance/spec.py`
for chapter 5); this module imports them all, so every arrow points from here to a spec module and
none back. Sweep files, the CLI and the report build and read specs through here.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from ballbot_lab.balance.spec import BalanceSpec
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.spec import (
    HUMANOID_KINDS,
    Ch4PolicySpec,
    FreeFallSpec,
    PolicySpec,
    PoseDatasetSpec,
    build_spec,
    spec_to_dict,
    upgraded,
)

SPEC_KINDS: dict[str, type] = {
    FreeFallSpec.kind: FreeFallSpec,
    PolicySpec.kind: PolicySpec,
    PoseDatasetSpec.kind: PoseDatasetSpec,
    Ch4PolicySpec.kind: Ch4PolicySpec,
    BalanceSpec.kind: BalanceSpec,
}


def spec_from_dict(kind: str, data: dict[str, Any], where: str = "spec") -> Any:
    """Build and validate a spec of `kind` from (possibly partial) nested data.

    Unknown keys name the closest valid one; wrong types name the key and the expected type.
    """
    if kind not in SPEC_KINDS:
        raise UserError(f"unknown run kind {kind!r}; choose one of {', '.join(SPEC_KINDS)}{closest(kind, SPEC_KINDS)}")
    return build_spec(SPEC_KINDS[kind], data, where)


def spec_from_json(text: str) -> Any:
    """Inverse of `spec.canonical_json`: the spec stored with a run."""
    payload = json.loads(text)
    return stored_spec(payload["kind"], payload["spec"])


def stored_spec(kind: str, data: dict[str, Any]) -> Any:
    """The spec of a stored run (see `spec.upgraded`)."""
    return spec_from_dict(kind, upgraded(kind, data), where="stored spec")


def physics_id(kind: str, data: dict[str, Any]) -> str:
    """A short id of what makes two free falls from the same seed the same: the physics (rate and
    contact), the fall start, the ground rule and whether the ball counts. Rows of a table must
    share it; `data` is a stored (possibly pre-physics) spec."""
    if kind not in HUMANOID_KINDS:
        raise ValueError(f"runs of kind {kind!r} have no humanoid physics")
    spec = stored_spec(kind, data)
    key = {
        "physics": spec_to_dict(spec.physics),
        "init": spec_to_dict(spec.init),
        "ground": spec_to_dict(spec.ground),
        "count_ball": spec.count_ball,
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return f"ph-{digest[:8]}"


def describe_physics(kind: str, data: dict[str, Any]) -> str:
    """One line naming a stored spec's physics: "400 Hz, contact 0.012 s / 1.0, heading 240-300 deg"."""
    spec = stored_spec(kind, data)
    p, i = spec.physics, spec.init
    return (
        f"{p.hz:g} Hz physics, contact {p.contact_timeconst:.4g} s / {p.contact_dampratio:.3g}, "
        f"tilt {i.tilt_min_deg:.3g}-{i.tilt_max_deg:.3g} deg, heading {i.heading_min_deg:.4g}-"
        f"{i.heading_max_deg:.4g} deg"
    )
