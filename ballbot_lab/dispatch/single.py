"""One run now, in this process's own worker: the `freefall` and `train` commands' run, and a stored
run's evaluation done again (`evaluate`)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import canonical_json, check_memory, run_id
from ballbot_lab.dispatch.core import Task
from ballbot_lab.dispatch.local import run_tasks
from ballbot_lab.experiments import spec_from_json, with_capability
from ballbot_lab.store import Store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, record_trusted


def run_one(
    store: Store, spec: Any, run_root: Path, *, on_start: Callable[[str, str], None] | None = None
) -> store_runs.RunRecord:
    """Register `spec`'s run and run it now on one local worker unless it is stored done; a failed
    run is requeued first. Returns the run as stored afterwards: `status` is "done", or tells why not
    (`error`).

    `on_start(run_id, status)` is called once the run is registered, with its stored status before
    anything runs ("done": nothing will). Ctrl-C raises KeyboardInterrupt with the run marked interrupted.
    """
    rid = run_id(spec)
    with store.session() as s:
        store_runs.register_run(s, rid, spec.kind, canonical_json(spec))
        status = store_runs.resolve_run(s, rid).status
        if status == "failed":
            store_runs.requeue(s, [rid])
    if on_start is not None:
        on_start(rid, status)
    if status != "done":
        run_tasks(store, [Task(rid, spec)], run_root, jobs=1, progress=False)
    with store.session() as s:
        return store_runs.resolve_run(s, rid)


def reevaluate(
    store: Store,
    run: str,
    run_root: Path,
    *,
    episodes: int | None = None,
    test_arms: Sequence[str] = (),
    trust_changed: bool = False,
) -> tuple[str, list[tuple[str, int, float]]]:
    """Evaluate a stored, done policy or balance run (id or unique prefix) again and replace its
    evaluation rows and files in one transaction; its training curves are kept.

    `episodes` and `test_arms` override the spec's evaluation settings. The run's folder must lie
    under `run_root` (nothing is written outside it), and the stored files the evaluation loads
    must still have their stored checksums (UserError otherwise, before anything runs), unless
    `trust_changed`: then each changed one is used and recorded in the run's history. Returns the
    run id and all of its metrics as stored afterwards.
    """
    files = RunFiles(run_root, trust_changed=trust_changed)
    with store.session() as s:
        record = store_runs.resolve_run(s, run)
        artifacts = store_results.list_artifacts(s, record.id)
    exp = with_capability(record.kind, "evaluate", record.id)
    if record.status != "done":
        raise UserError(f"run {record.id} is {record.status}; finish it first (ballbot-lab sweep or train)")
    if record.kind == "balance" and test_arms:
        raise UserError("--test-arms is for policy runs; a balance run has no arm configurations")
    spec = spec_from_json(json.dumps(record.spec))
    overrides = {k: v for k, v in {"episodes": episodes, "test_arms": tuple(test_arms)}.items() if v}
    if overrides:
        spec = dataclasses.replace(spec, eval=dataclasses.replace(spec.eval, **overrides))
        spec.validate("evaluate")
        check_memory(spec, "evaluate")
    run_dir = files.writable_run_dir(record)
    files.verify(record, artifacts, exp.evaluate_reads)
    assert exp.evaluate is not None
    rows, written = exp.evaluate(spec, run_dir)
    with store.session() as s:
        store_results.delete_results_with_prefix(s, record.id, list(exp.eval_prefixes))
        store_results.add_metrics(s, record.id, rows)
        for a in written:
            store_results.add_artifact(s, record.id, a.name, files.stored_path(a.path), a.sha256, a.size)
        record_trusted(s, files, "evaluate")
        return record.id, store_results.get_metrics(s, record.id)
