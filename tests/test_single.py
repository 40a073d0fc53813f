"""dispatch/single: one run now (`run_one`, behind `freefall` and `train`) and `reevaluate`: its checks,
where it writes (only under the run root it is given) and what it loads (only files that still have
their stored checksums)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import pytest
from sqlalchemy import text

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Artifact, JobResult
from ballbot_lab.core.spec import canonical_json, run_id
from ballbot_lab.dispatch.core import store_result
from ballbot_lab.dispatch.single import reevaluate, run_one
from ballbot_lab.experiments import spec_from_dict
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.store import open_store
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import sha256_of


def test_run_one_runs_a_new_spec_once_and_reuses_it(tmp_path):
    spec = FreeFallSpec(episodes=2)
    seen: list[tuple[str, str]] = []
    with open_store(str(tmp_path / "r.sqlite")) as store:
        first = run_one(store, spec, tmp_path / "runs", on_start=lambda rid, status: seen.append((rid, status)))
        again = run_one(store, spec, tmp_path / "runs", on_start=lambda rid, status: seen.append((rid, status)))
        with store.session() as s:
            episodes = store_results.freefall_episodes(s, [first.id])[first.id]
    assert first.status == again.status == "done"
    assert first.id == again.id == seen[0][0] == seen[1][0]
    assert seen[0][1] != "done" and seen[1][1] == "done"  # the second call runs nothing
    assert again.attempts == first.attempts
    assert len(episodes) == 2


def test_reevaluate_refuses_a_run_without_an_evaluation(tmp_path):
    with open_store(str(tmp_path / "r.sqlite")) as store:
        record = run_one(store, FreeFallSpec(episodes=1), tmp_path / "runs")
        with pytest.raises(UserError, match=f"run {record.id} is a freefall run; evaluate takes policy and balance"):
            reevaluate(store, record.id[:6], tmp_path / "runs")


# A policy run whose evaluation is cheap: the scripted reflex (nothing to train), few slow-rate falls.
REFLEX = {"arms": "along", "controller": "reflex", "sim": {"sim_hz": 50.0, "control_hz": 50.0}, "eval": {"episodes": 3}}


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): sha256_of(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def test_reevaluate_on_a_copied_database_writes_only_into_the_copy(tmp_path):
    original, copy = tmp_path / "original", tmp_path / "copy"
    with open_store(str(original / "results.sqlite")) as store:
        record = run_one(store, spec_from_dict("policy", REFLEX), original / "runs")
    assert record.status == "done" and record.run_dir == record.id  # relative to the run root
    shutil.copytree(original, copy)
    before = _digests(original)
    with open_store(str(copy / "results.sqlite"), create=False) as store:
        rid, metrics = reevaluate(store, record.id, copy / "runs", episodes=2)
        with store.session() as s:
            stored = {a.name: a for a in store_results.list_artifacts(s, rid)}
    assert len([m for m in metrics if m[0] == "eval/along/episode_max_fz"]) == 2
    assert _digests(original) == before  # the original's files are as they were
    trace = stored["eval_traces/along"]
    assert trace.path == f"{rid}/eval_along.npz" and sha256_of(copy / "runs" / trace.path) == trace.sha256
    with open_store(str(original / "results.sqlite"), create=False) as store, store.session() as s:
        for a in store_results.list_artifacts(s, rid):
            assert sha256_of(original / "runs" / a.path) == a.sha256


def test_reevaluate_writes_only_under_the_run_root(tmp_path):
    with open_store(str(tmp_path / "results.sqlite")) as store:
        record = run_one(store, spec_from_dict("policy", REFLEX), tmp_path / "runs")
        with store.session() as s:  # as migration 0005 leaves a run written under another root
            s.execute(text("UPDATE runs SET run_dir = :d"), {"d": str(tmp_path / "runs" / record.id)})
        with pytest.raises(UserError, match=rf"outside the run root {tmp_path / 'elsewhere'}.*--run-root"):
            reevaluate(store, record.id, tmp_path / "elsewhere")
        assert not (tmp_path / "elsewhere").exists()
        reevaluate(store, record.id, tmp_path / "runs", episodes=2)  # the root it lies under: fine


def _policy(path: Path, seed: int) -> None:
    """A TorchScript policy of the chapter 3 shape (obs 52 -> actions 14), like a training's export."""
    import torch

    torch.manual_seed(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # TorchScript is deprecated, and still what rsl-rl exports
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(torch.nn.Linear(52, 14)).save(str(path))


def _stored_ppo_run(store, root: Path, seed: int) -> str:
    """A done PPO policy run stored as the coordinator stores one, its policy a small linear one."""
    # the last policy is the one evaluated: the run has no validation (and so no best export)
    spec = spec_from_dict(
        "policy",
        {
            **REFLEX,
            "controller": "ppo",
            "seed": seed,
            "validation": {"every": 0},
            "eval": {**REFLEX.get("eval", {}), "checkpoint": "last"},
        },
    )
    rid = run_id(spec)
    with store.session() as s:
        store_runs.register_run(s, rid, "policy", canonical_json(spec))
        attempt = store_runs.claim_run(s, rid, host="test", pid=1)
    path = root / rid / "train" / "checkpoints" / "policy.pt"
    _policy(path, seed)
    assert store_result(
        store, rid, JobResult(artifacts=[Artifact.of("policy_torchscript", path)]), root, attempt=attempt
    )
    return rid


def test_a_swapped_policy_is_refused_unless_trusted_and_then_recorded(tmp_path):
    root = tmp_path / "runs"
    with open_store(str(tmp_path / "results.sqlite")) as store:
        mine, other = _stored_ppo_run(store, root, 1), _stored_ppo_run(store, root, 2)
        policy = root / mine / "train" / "checkpoints" / "policy.pt"
        stored = sha256_of(policy)
        shutil.copyfile(root / other / "train" / "checkpoints" / "policy.pt", policy)
        swapped = sha256_of(policy)
        with pytest.raises(UserError) as refused:
            reevaluate(store, mine, root)
        assert str(policy) in str(refused.value) and stored in str(refused.value) and swapped in str(refused.value)
        assert "--trust-changed-artifacts" in str(refused.value)
        with store.session() as s:
            assert store_results.get_metrics(s, mine) == [("sim_steps", 0, 0.0)]  # nothing evaluated
            assert store_runs.run_events(s, mine) == []
        rid, metrics = reevaluate(store, mine, root, episodes=1, trust_changed=True)
        assert any(key == "eval/along/mean_max_fz" for key, _, _ in metrics)
        with store.session() as s:
            (event,) = store_runs.run_events(s, mine)
        assert event.kind == "trusted_changed_artifact"
        assert all(word in event.detail for word in ("evaluate", "policy_torchscript", stored, swapped))
