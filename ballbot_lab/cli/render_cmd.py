"""`render`: a stored run's fall (or balancing test) drawn offscreen, as an MP4 and a PNG film strip."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ballbot_lab.cli.common import (
    Db,
    RunRoot,
    TrustChanged,
    check_output,
    check_run_id,
    open_db,
    run_root_for,
    user_errors,
)
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import ReplayRequest
from ballbot_lab.experiments import spec_from_json, with_capability
from ballbot_lab.store import DEFAULT_URL
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.store.files import RunFiles, record_trusted

FPS = 30.0


@user_errors
def render(
    run: Annotated[str, typer.Argument(help="Id (or unique prefix) of a freefall, policy or balance run.")],
    out: Annotated[Path, typer.Option("--out", help="MP4 to write; the film strip goes beside it as .png.")] = Path(
        "fall.mp4"
    ),
    episode: Annotated[
        int, typer.Option(min=0, help="Which episode (test fall, or balancing test episode) of the run.")
    ] = 0,
    test_arms: Annotated[
        str | None, typer.Option("--test-arms", help="Policy runs: the test configuration (default: the first).")
    ] = None,
    free: Annotated[
        bool, typer.Option("--free", help="Policy runs: draw the free fall from the same state instead.")
    ] = False,
    run_root: RunRoot = None,
    trust_changed: TrustChanged = False,
    db: Db = DEFAULT_URL,
) -> None:
    """Draw one fall (or balancing test episode) of a stored run offscreen (MuJoCo's renderer on
    EGL): MP4 and PNG film strip. The run's files it reads (policy, test trace) must still have the
    checksums the run stored.

    Example: ballbot-lab render 3f2a --out fall.mp4
    """
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out {out}: give a .mp4 path (the film strip is written beside it as .png)")
    # both files, before the episode is simulated and drawn (seconds to minutes)
    check_output("--out", out)
    check_output("--out", out.with_suffix(".png"))
    check_run_id(run)
    # Reading only, unless a changed artifact may be used: that goes into its run's history.
    store = open_db(db, create=False, read_only=not trust_changed)
    with store.session() as s:
        record = store_runs.resolve_run(s, run)
        artifacts = store_results.list_artifacts(s, record.id)
    exp = with_capability(record.kind, "replay", record.id)
    assert exp.replay is not None
    files = RunFiles(run_root_for(db, run_root), trust_changed=trust_changed)
    verified = files.verify(record, artifacts, exp.replay_reads)
    located = {a.name: files.artifact_path(record, a) for a in artifacts}
    request = ReplayRequest(record.id, record.status, episode, test_arms, free, located | verified)
    replay = exp.replay(spec_from_json(json.dumps(record.spec)), files.run_dir(record), request)
    if files.trusted:
        with store.session() as s:
            record_trusted(s, files, "render")
    from ballbot_lab.render import render_rollout

    stride = max(1, round(1.0 / (FPS * replay.frame_dt)))
    extra = {} if replay.trunk_body is None else {"trunk_body": replay.trunk_body}
    frames = replay.qpos[::stride]
    mp4, png = render_rollout(replay.model, frames, out, fps=1.0 / (stride * replay.frame_dt), **extra)
    typer.echo(f"wrote {mp4} and {png} ({len(frames)} frames)")
