"""Training settings: which spec fields tell apart runs of one method that were trained differently.

A tuned recipe beside Table 3.1's values, or two budgets of one method, are different trainings: a
figure draws them as separate lines and a table must not average them as seeds of one method. Both
ask the same question of a group of runs: the dotted spec fields (`core.spec.flat_fields`), but the
ones the caller ignores, whose values differ among them.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping
from typing import Any


def differing_fields(flat: Mapping[str, Mapping[str, Any]], ignore: Collection[str]) -> list[str]:
    """The fields (sorted, `ignore` left out) whose values are not the same in all of `flat`'s runs
    (run id -> flat spec); a field one run lacks differs from one the others have."""
    keys = sorted({k for spec in flat.values() for k in spec} - set(ignore))
    return [k for k in keys if len({json.dumps(spec.get(k), default=str) for spec in flat.values()}) > 1]


def settings_label(flat_spec: Mapping[str, Any], fields: Collection[str]) -> str:
    """`field=value, ...` of one run's `fields` (empty where there are none)."""
    return ", ".join(f"{k}={flat_spec.get(k)}" for k in fields)
