"""`bench`: throughput figures, reported as ratios against a baseline measured in the same run."""

from __future__ import annotations

from typing import Annotated

import typer

from ballbot_lab.cli.common import user_errors

bench_app = typer.Typer(help="Measure throughput against a baseline in the same run.", no_args_is_help=True)


@bench_app.command("freefall")
@user_errors
def freefall(
    nsim: Annotated[int, typer.Option(min=1, help="Robots stepped together.")] = 64,
    sim_hz: Annotated[float, typer.Option("--sim-hz", min=1.0, help="Simulator rate, Hz.")] = 200.0,
    seconds: Annotated[float, typer.Option(min=0.1, help="Simulated seconds per robot.")] = 2.0,
    threads: Annotated[int, typer.Option(min=0, help="Batch threads (0: one per CPU).")] = 0,
    repeats: Annotated[int, typer.Option(min=1, help="Alternating repetitions; the best of each counts.")] = 3,
) -> None:
    """Sim steps/s of the free-fall engine and of a bare mujoco.batch.Batch loop, and their ratio.

    Example: ballbot-lab bench freefall --nsim 64 --sim-hz 200
    """
    from ballbot_lab.bench.freefall import bench_freefall

    r = bench_freefall(nsim=nsim, sim_hz=sim_hz, seconds=seconds, nthread=threads, repeats=repeats)
    typer.echo(f"model ballbot_humanoid, {r.nsim} robots x {r.steps} steps at {r.sim_hz:g} Hz, {r.nthread} threads")
    typer.echo(f"free-fall engine : {r.engine_steps_per_s:12,.0f} sim steps/s")
    typer.echo(f"bare Batch loop  : {r.bare_steps_per_s:12,.0f} sim steps/s")
    typer.echo(f"ratio            : {r.ratio:.3f}  (target >= 0.9)")
