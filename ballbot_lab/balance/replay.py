"""Chapter 5 replay for `render`: a balancing run's stored test episode (its `eval_trace` file)."""

from __future__ import annotations

from pathlib import Path

from ballbot_lab.balance import trace
from ballbot_lab.balance.model import load_balance_model
from ballbot_lab.balance.spec import BalanceSpec
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Replay, ReplayRequest


def replay_balance(spec: BalanceSpec, run_dir: Path, request: ReplayRequest) -> Replay:
    """Test episode `request.episode`'s states at the control rate, read from the stored trace."""
    if request.test_arms or request.free:
        raise UserError("--test-arms and --free are for policy runs; a balance run has neither")
    if request.status != "done":
        raise UserError(f"run {request.run_id} is {request.status}: no stored test episode to draw")
    path = request.artifacts.get(trace.TRACE_ARTIFACT)
    if path is None:
        raise UserError(
            f"run {request.run_id} has no stored test trace; `ballbot-lab evaluate {request.run_id}` writes one"
        )
    if not path.is_file():
        raise UserError(f"the run's test trace {path} is missing; `ballbot-lab evaluate` writes it again")
    stored = trace.load(path)
    if request.episode >= len(stored.qpos):
        raise UserError(f"--episode {request.episode}: the run has test episodes 0..{len(stored.qpos) - 1}")
    bm = load_balance_model(spec.paradigm)
    qpos = stored.qpos[request.episode, : int(stored.length[request.episode]) + 1]
    return Replay(bm.model, qpos, 1.0 / spec.sim.control_hz, trunk_body=bm.trunk_body)
