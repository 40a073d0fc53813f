"""dispatch/single: one run now (`run_one`, behind `freefall` and `train`) and `reevaluate`'s checks."""

from __future__ import annotations

import pytest

from ballbot_lab.core.errors import UserError
from ballbot_lab.dispatch.single import reevaluate, run_one
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.store import open_store
from ballbot_lab.store import results as store_results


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
