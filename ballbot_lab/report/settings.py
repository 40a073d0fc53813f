"""Training settings: which spec fields tell apart runs of one method that were trained differently.

A tuned recipe beside Table 3.1's values, or two budgets of one method, are different trainings: a
figure draws them as separate lines and a table must not average them as seeds of one method. Both
ask the same question of a group of runs: the dotted spec fields (`core.spec.flat_fields`), but the
ones the caller ignores, whose values differ among them (`settings_labels`). A table row then
counts one training's runs (`one_training`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Collection, Mapping
from typing import Any

from ballbot_lab.core.spec import flat_fields, spec_to_dict


def flat_specs(specs: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Run id -> spec as dotted fields (`core.spec.flat_fields`)."""
    return {rid: flat_fields(spec_to_dict(spec)) for rid, spec in specs.items()}


def settings_labels(
    flat: Mapping[str, Mapping[str, Any]], ignore: Collection[str], text: Callable[[Any], str] = str
) -> dict[str, str]:
    """Run id -> `field=value, ...` of the fields (sorted, `ignore` left out) whose values are not
    the same in all of `flat`'s runs (run id -> dotted spec); empty where they all agree. A field
    one run lacks differs from one the others have. `text` writes a value (default: exactly)."""
    keys = sorted({k for spec in flat.values() for k in spec} - set(ignore))
    differ = [k for k in keys if len({json.dumps(spec.get(k), default=str) for spec in flat.values()}) > 1]
    return {rid: ", ".join(f"{k}={text(spec.get(k))}" for k in differ) for rid, spec in flat.items()}


def short_value(value: Any) -> str:
    """A value as a legend shows it: a float to 4 significant digits (a tuned learning rate of
    0.0008017462433018334 reads 0.0008017), anything else as it is."""
    return repr(float(f"{value:.4g}")) if isinstance(value, float) else str(value)


def one_training(
    labels: Mapping[str, str], seeds: Mapping[str, int], finished: Mapping[str, Any], where: str
) -> tuple[list[str], list[str]]:
    """Of the runs of one table row (run id -> its `settings_label` among them, its seed, when it
    finished), the ids of those trained alike, so that a row averages seeds of one training and never
    two trainings: the training with the most seeds (ties: the most recently finished run's). And a
    note, where some were left out, naming them (`where` names the row)."""
    groups: dict[str, list[str]] = {}
    for rid, label in labels.items():
        groups.setdefault(label, []).append(rid)
    if len(groups) < 2:
        return list(labels), []

    def rank(label: str) -> tuple[int, Any]:
        return len({seeds[rid] for rid in groups[label]}), max(finished[rid] for rid in groups[label])

    chosen = max(groups, key=rank)
    others = "; ".join(f"{len(ids)} trained with {label}" for label, ids in sorted(groups.items()) if label != chosen)
    return groups[chosen], [
        f"{where}: runs of {len(groups)} different trainings; counted those with {chosen} "
        f"({rank(chosen)[0]} seeds), left out {others}; pick one with --sweep."
    ]
