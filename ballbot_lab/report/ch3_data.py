"""Chapter 3 results out of the database: the frames the table and figure builders take.

Episodes of every stored, finished policy run are pooled per (method, training configuration,
test configuration); the five metrics are computed from those stored per-episode values.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from ballbot_lab.errors import UserError
from ballbot_lab.report.metrics import METRICS, five_metrics
from ballbot_lab.spec import spec_from_dict
from ballbot_lab.store import repo


def policy_runs(s: Session, sweep: str | None) -> list[repo.RunRecord]:
    return repo.list_runs(s, sweep=sweep, status="done", kind="policy")


def method_of(record: repo.RunRecord) -> str:
    return spec_from_dict("policy", record.spec["spec"]).method


def ch3_results(s: Session, train: str, test: str, sweep: str | None = None) -> pd.DataFrame:
    """One row per method trained on `train` and tested on `test`: pooled episodes' five metrics and
    the free fall's on the same seeds (columns `free_<metric>`)."""
    runs = [r for r in policy_runs(s, sweep) if r.spec["spec"]["arms"] == train]
    metrics = repo.metrics_of_runs(s, [r.id for r in runs])
    pooled: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in runs:
        bucket = pooled[method_of(r)]
        for key, _, value in metrics[r.id]:
            parts = key.split("/")
            if len(parts) == 3 and parts[1] == test and parts[2].startswith("episode_"):
                bucket[f"{parts[0]}/{parts[2]}"].append(value)
    rows = []
    for method, values in pooled.items():
        if not values["eval/episode_max_fz"] or not values["free/episode_max_fz"]:
            continue
        ours = five_metrics(values["eval/episode_max_force_norm"], values["eval/episode_max_fz"])
        free = five_metrics(values["free/episode_max_force_norm"], values["free/episode_max_fz"])
        rows.append({"method": method, "train": train, "test": test,
                     "episodes": len(values["eval/episode_max_fz"]), **ours,
                     **{f"free_{m}": free[m] for m in METRICS},
                     "free_episodes": len(values["free/episode_max_fz"])})
    columns = ["method", "train", "test", "episodes", *METRICS, *(f"free_{m}" for m in METRICS), "free_episodes"]
    return pd.DataFrame(rows, columns=columns)


def ch3_traces(s: Session, train: str, test: str, sweep: str | None = None
               ) -> dict[str, tuple[np.ndarray, tuple[str, ...], float]]:
    """Per method, the worst test episode's per-body F_z trace (and the free fall's), read from the
    artifacts the database lists; a file whose checksum differs from the stored one is an error."""
    traces: dict[str, tuple[np.ndarray, tuple[str, ...], float]] = {}
    best: dict[str, float] = {}
    for r in policy_runs(s, sweep):
        if r.spec["spec"]["arms"] != train or not r.run_dir:
            continue
        art = next((a for a in repo.list_artifacts(s, r.id) if a.name == f"eval_traces/{test}"), None)
        if art is None:
            continue
        path = Path(r.run_dir).parent / art.path
        if not path.is_file():
            raise UserError(f"trace file {path} of run {r.id} is missing")
        if hashlib.sha256(path.read_bytes()).hexdigest() != art.sha256:
            raise UserError(f"trace file {path} of run {r.id} does not match its stored checksum")
        with np.load(path) as data:
            bodies, dt = tuple(str(b) for b in data["bodies"]), float(data["dt"])
            for label, key in ((method_of(r), "policy_fz"), ("Free Fall", "free_fz")):
                fz = data[key]
                peak = float(fz.max()) if fz.size else -np.inf
                if label not in best or peak > best[label]:  # the worst episode over pooled runs
                    best[label], traces[label] = peak, (fz, bodies, dt)
    return traces
