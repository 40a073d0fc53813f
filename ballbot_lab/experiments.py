"""The registry of run kinds: one `Experiment` per kind, naming everything the rest of the tool needs
to know about it.

A kind's code lives in its chapter's package (`falls/` chapter 3, `poses/` chapter 4, `balance/`
chapter 5); this module imports them and is imported by the sweep reader, the executors, the report
and the CLI, so every arrow points from here down into a chapter and none back. Adding a kind is one
`Experiment(...)` entry here and its package.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from ballbot_lab.balance.job import evaluate_balance, run_balance
from ballbot_lab.balance.replay import replay_balance
from ballbot_lab.balance.spec import BalanceSpec, upgrade_stored_balance
from ballbot_lab.balance.trace import TRACE_ARTIFACT
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.results import Artifact, JobResult, Replay, ReplayRequest
from ballbot_lab.core.spec import build_spec, spec_to_dict, with_legacy
from ballbot_lab.falls.freefall_job import run_freefall
from ballbot_lab.falls.policy_job import evaluate_controller, run_policy
from ballbot_lab.falls.replay import replay_freefall, replay_policy
from ballbot_lab.falls.spec import FreeFallSpec, PolicySpec
from ballbot_lab.humanoid.spec import with_stored_physics
from ballbot_lab.poses.job import check_inputs as check_ch4_inputs
from ballbot_lab.poses.job import run_ch4
from ballbot_lab.poses.spec import Ch4PolicySpec, PoseDatasetSpec
from ballbot_lab.rl.config import BEST_POLICY_ARTIFACT, POLICY_ARTIFACT

Rows = list[tuple[str, int, float]]


@dataclass(frozen=True)
class Experiment:
    """What one run kind is: its spec, its job, and what the commands may do with a stored run of it."""

    kind: str
    spec_class: type
    run: Callable[..., JobResult] | None
    """`run(spec, run_dir, nthread=)`: the job a worker performs (None: the kind is not run as a job;
    `cluster` builds pose datasets itself)."""
    describe: Callable[[Any], str]
    """One line of what a run of this spec does (printed by `freefall` / `train` as it starts)."""
    humanoid: bool = False
    """Steps the chapter 3-4 humanoid, so it has a physics section and a physics id."""
    trains: Callable[[Any], bool] = lambda spec: False
    """Whether a run of this spec trains a PPO policy (the dry run shows its budget)."""
    evaluate: Callable[[Any, Path], tuple[Rows, list[Artifact]]] | None = None
    """`evaluate(spec, run_dir)`: test a done run again (`ballbot-lab evaluate`)."""
    eval_prefixes: tuple[str, ...] = ()
    """The metric and artifact name prefixes `evaluate` writes, and so replaces."""
    evaluate_reads: tuple[str, ...] = ()
    """The stored artifacts `evaluate` loads (by name), checked against their checksums first."""
    replay: Callable[[Any, Path, ReplayRequest], Replay] | None = None
    """`replay(spec, run_dir, request)`: one episode as states to draw (`ballbot-lab render`)."""
    replay_reads: tuple[str, ...] = ()
    """The stored artifacts `replay` loads (by name), checked against their checksums first."""
    inputs: Callable[[Session, Sequence[Any]], list[str]] | None = None
    """`inputs(session, specs)`: what runs of these specs read from the database and it lacks, one
    sentence each; a sweep with any stops before its first run (None: they read nothing)."""
    upgrades: tuple[Callable[[dict[str, Any]], dict[str, Any]], ...] = ()
    """Rewrites of a stored spec's data, applied in order after the legacy fill (`with_legacy`) and
    the physics upgrade, for a stored value whose meaning changed (not a field that was added)."""

    @property
    def sweepable(self) -> bool:
        return self.run is not None


def _describe_policy(spec: PolicySpec) -> str:
    if spec.controller == "ppo":
        return f"training {spec.method} on {spec.arms}, {spec.ppo.iterations} PPO iterations, then evaluating"
    return f"evaluating the {spec.method.lower()} on {spec.arms}"


def _describe_balance(spec: BalanceSpec) -> str:
    if spec.controller == "lqr":
        return f"testing the LQR on the {spec.paradigm} model"
    return (
        f"training a balancing policy on the {spec.paradigm} model, {spec.ppo.iterations} PPO iterations, then testing"
    )


EXPERIMENTS: dict[str, Experiment] = {
    e.kind: e
    for e in (
        Experiment(
            FreeFallSpec.kind,
            FreeFallSpec,
            run_freefall,
            lambda s: f"{s.episodes} free falls of {s.arms}",
            humanoid=True,
            replay=replay_freefall,
        ),
        Experiment(
            PolicySpec.kind,
            PolicySpec,
            run_policy,
            _describe_policy,
            humanoid=True,
            trains=lambda s: s.controller == "ppo",
            evaluate=evaluate_controller,
            eval_prefixes=("eval/", "free/", "reduction/", "eval_traces/"),
            evaluate_reads=(POLICY_ARTIFACT, BEST_POLICY_ARTIFACT),
            replay=replay_policy,
            replay_reads=(POLICY_ARTIFACT, BEST_POLICY_ARTIFACT),
        ),
        Experiment(
            PoseDatasetSpec.kind,
            PoseDatasetSpec,
            None,
            lambda s: f"free falls of {len(s.poses) or 625} poses, {s.episodes_per_pose} each",
            humanoid=True,
        ),
        Experiment(
            Ch4PolicySpec.kind,
            Ch4PolicySpec,
            run_ch4,
            lambda s: f"training the {s.method} method on clustering {s.clustering}, then evaluating",
            humanoid=True,
            trains=lambda s: True,
            inputs=check_ch4_inputs,
        ),
        Experiment(
            BalanceSpec.kind,
            BalanceSpec,
            run_balance,
            _describe_balance,
            trains=lambda s: s.controller == "ppo",
            evaluate=evaluate_balance,
            eval_prefixes=("eval/", TRACE_ARTIFACT),
            evaluate_reads=(POLICY_ARTIFACT,),
            replay=replay_balance,
            replay_reads=(TRACE_ARTIFACT,),
            upgrades=(upgrade_stored_balance,),
        ),
    )
}

SPEC_KINDS: dict[str, type] = {kind: e.spec_class for kind, e in EXPERIMENTS.items()}
SWEEP_KINDS: tuple[str, ...] = tuple(kind for kind, e in EXPERIMENTS.items() if e.sweepable)
HUMANOID_KINDS: tuple[str, ...] = tuple(kind for kind, e in EXPERIMENTS.items() if e.humanoid)


def experiment(kind: str) -> Experiment:
    """The experiment of `kind`; an unknown kind names the closest one."""
    if kind not in EXPERIMENTS:
        raise UserError(
            f"unknown run kind {kind!r}; choose one of {', '.join(EXPERIMENTS)}{closest(kind, EXPERIMENTS)}"
        )
    return EXPERIMENTS[kind]


def with_capability(kind: str, what: str, run_id: str) -> Experiment:
    """The experiment of a stored run that must support `what` ("evaluate" or "replay"), else a
    UserError naming the kinds that do."""
    e = experiment(kind)
    if getattr(e, what) is None:
        able = [k for k, other in EXPERIMENTS.items() if getattr(other, what) is not None]
        command = "render" if what == "replay" else what
        names = ", ".join(able[:-1]) + f" and {able[-1]}" if len(able) > 1 else able[0]
        raise UserError(f"run {run_id} is a {kind} run; {command} takes {names} runs")
    return e


def spec_from_dict(kind: str, data: dict[str, Any], where: str = "spec") -> Any:
    """Build and validate a spec of `kind` from (possibly partial) nested data.

    Unknown keys name the closest valid one; wrong types name the key and the expected type.
    """
    return build_spec(experiment(kind).spec_class, data, where)


def spec_from_json(text: str) -> Any:
    """Inverse of `core.spec.canonical_json`: the spec stored with a run."""
    payload = json.loads(text)
    return stored_spec(payload["kind"], payload["spec"])


def stored_spec(kind: str, data: dict[str, Any]) -> Any:
    """The spec of a stored run: fields added since it was stored at the value it ran with (the spec
    class's `LEGACY`, `core.spec.with_legacy`), humanoid specs stored before the physics section
    with the physics they ran on (`humanoid.spec.with_stored_physics`), then the kind's own
    `Experiment.upgrades` (e.g. balance specs stored before the thesis' planar model,
    `balance.spec.upgrade_stored_balance`)."""
    e = experiment(kind)
    data = with_legacy(e.spec_class, data)
    if e.humanoid:
        data = with_stored_physics(data)
    for upgrade in e.upgrades:
        data = upgrade(data)
    return spec_from_dict(kind, data, where="stored spec")


def physics_id(kind: str, data: dict[str, Any]) -> str:
    """A short id of what makes two free falls from the same seed the same: the physics (rate and
    contact), the fall start, the ground rule and whether the ball counts. Rows of a table must
    share it; `data` is a stored (possibly pre-physics) spec. The engine is part of it (float32
    falls are not float64 falls), left out of the key for the reference engine so that the ids of
    runs stored before engines were selectable stay as they were."""
    if kind not in HUMANOID_KINDS:
        raise ValueError(f"runs of kind {kind!r} have no humanoid physics")
    spec = stored_spec(kind, data)
    key: dict[str, Any] = {
        "physics": spec_to_dict(spec.physics),
        "init": spec_to_dict(spec.init),
        "ground": spec_to_dict(spec.ground),
        "count_ball": spec.count_ball,
    }
    if spec.sim.engine != "mujoco":
        key["engine"] = spec.sim.engine
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return f"ph-{digest[:8]}"


def describe_physics(kind: str, data: dict[str, Any]) -> str:
    """One line naming a stored spec's physics and engine: "400 Hz physics, contact 0.012 s / 1.0,
    tilt 5-10 deg, heading 240-300 deg, engine mujoco.batch (C MuJoCo, float64)"."""
    spec = stored_spec(kind, data)
    p, i = spec.physics, spec.init
    return (
        f"{p.hz:g} Hz physics, contact {p.contact_timeconst:.4g} s / {p.contact_dampratio:.3g}, "
        f"tilt {i.tilt_min_deg:.3g}-{i.tilt_max_deg:.3g} deg, heading {i.heading_min_deg:.4g}-"
        f"{i.heading_max_deg:.4g} deg, engine {ENGINE_NAMES[spec.sim.engine]}"
    )


ENGINE_COLUMN = {"mujoco": "mujoco.batch", "warp": "mujoco_warp"}
"""`sim.engine` as the export's `engine` column names it."""
ENGINE_NAMES = {"mujoco": "mujoco.batch (C MuJoCo, float64)", "warp": "MuJoCo Warp (float32)"}
"""How reports' physics notes name `sim.engine`."""
