"""`bench`: throughput figures, reported as ratios against a baseline measured in the same run."""

from __future__ import annotations

from typing import Annotated

import typer

from ballbot_lab.cli.common import Device, Engine, check_robots, in_range, user_errors
from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.core.spec import MAX_ENVS, MAX_EPISODE_S, MAX_RATE_HZ, MIN_RATE_HZ
from ballbot_lab.engines.base import require

bench_app = typer.Typer(help="Measure throughput against a baseline in the same run.", no_args_is_help=True)


@bench_app.command("freefall")
@user_errors
def freefall(
    nsim: Annotated[int, typer.Option(min=1, max=MAX_ENVS, help="Robots stepped together.")] = 64,
    sim_hz: Annotated[
        float, typer.Option("--sim-hz", callback=in_range(MIN_RATE_HZ, MAX_RATE_HZ, " Hz"), help="Simulator rate, Hz.")
    ] = 200.0,
    seconds: Annotated[
        float, typer.Option(callback=in_range(0.1, MAX_EPISODE_S, " s"), help="Simulated seconds per robot.")
    ] = 5.0,
    threads: Annotated[int, typer.Option(min=0, help="Batch threads (0: one per CPU).")] = 0,
    repeats: Annotated[int, typer.Option(min=1, help="Alternating repetitions; the best of each counts.")] = 5,
) -> None:
    """Sim steps/s of the free-fall engine and of a bare mujoco.batch.Batch loop, and their ratio.

    Example: ballbot-lab bench freefall --nsim 64 --sim-hz 200
    """
    from ballbot_lab.bench.freefall import bench_freefall

    check_robots("--nsim", nsim)
    r = bench_freefall(nsim=nsim, sim_hz=sim_hz, seconds=seconds, nthread=threads, repeats=repeats)
    typer.echo(f"model ballbot_humanoid, {r.nsim} robots x {r.steps} steps at {r.sim_hz:g} Hz, {r.nthread} threads")
    typer.echo(f"free-fall engine : {r.engine_steps_per_s:12,.0f} sim steps/s")
    typer.echo(f"bare Batch loop  : {r.bare_steps_per_s:12,.0f} sim steps/s")
    typer.echo(f"ratio            : {r.ratio:.3f}  (target >= 0.9)")


@bench_app.command("train")
@user_errors
def train(
    num_envs: Annotated[
        int, typer.Option("--num-envs", "--envs", min=4, max=MAX_ENVS, help="Robots per PPO batch.")
    ] = 512,
    horizon: Annotated[int, typer.Option(min=1, help="Control steps per robot per PPO iteration.")] = 24,
    control_hz: Annotated[
        float,
        typer.Option(
            "--control-hz",
            callback=in_range(MIN_RATE_HZ, 200.0, " Hz"),
            help="Controller rate (nominal simulator 200 Hz, physics at physics.hz).",
        ),
    ] = 12.5,
    steps: Annotated[int, typer.Option(min=1, help="Env steps timed per repetition.")] = 48,
    iterations: Annotated[int, typer.Option(min=1, help="PPO iterations timed for the split.")] = 3,
    threads: Annotated[int, typer.Option(min=0, help="Batch threads (0: one per CPU).")] = 0,
    policy_seed: Annotated[
        int, typer.Option(min=0, help="torch seed of the untrained policy (its arm motions set the physics).")
    ] = 0,
    engine: Engine = None,
    device: Device = None,
) -> None:
    """Env steps/s with the policy in the loop against the bare batch engine (the 12.5 Hz method by
    default; the two timed in lockstep, one env step of each in turn), and the time of a PPO
    iteration split into simulation and learning. With --engine warp: the same short training on the
    CPU engine and on MuJoCo Warp, side by side.

    Example: ballbot-lab bench train --num-envs 512 --control-hz 12.5 ;
    ballbot-lab bench train --engine warp --num-envs 4096
    """
    from ballbot_lab.bench.train import bench_train, engine_training

    if abs(200.0 / control_hz - round(200.0 / control_hz)) > 1e-9:
        raise UserError(f"--control-hz {control_hz} does not divide the 200 Hz simulator rate")
    check_robots("--num-envs", num_envs)
    if engine == "warp":
        require(engine)
        typer.echo(f"{num_envs} robots, controller {control_hz:g} Hz / simulator 200 Hz, {iterations} PPO iterations")
        head = ("engine", "sim / PPO on", "env steps/s", "physics steps/s", "sim s/it", "PPO s/it")
        typer.echo("{:<8} {:<16} {:>12} {:>16} {:>9} {:>9}".format(*head))
        for name in ("mujoco", "warp"):
            t = engine_training(name, num_envs, horizon, control_hz, iterations, nthread=threads)
            typer.echo(
                f"{t.engine:<8} {t.device:<16} {t.env_steps_per_s:12,.0f} {t.physics_steps_per_s:16,.0f} "
                f"{t.collection_s_per_iteration:9.2f} {t.learning_s_per_iteration:9.2f}"
            )
        return
    r = bench_train(
        num_envs=num_envs,
        horizon=horizon,
        control_hz=control_hz,
        steps=steps,
        iterations=iterations,
        nthread=threads,
        policy_seed=policy_seed,
    )
    typer.echo(
        f"{r.num_envs} robots, controller {control_hz:g} Hz / simulator 200 Hz, physics {r.physics_hz:g} Hz "
        f"({r.decimation} physics steps per env step); untrained policy, seed {r.policy_seed}; timed in lockstep"
    )
    typer.echo(f"bare batch engine, arms held      : {r.bare_env_steps_per_s:10,.0f} env steps/s")
    typer.echo(f"the loop's own physics, no loop   : {r.replay_env_steps_per_s:10,.0f} env steps/s")
    typer.echo(f"policy in the loop                : {r.policy_env_steps_per_s:10,.0f} env steps/s")
    typer.echo(f"ratio to the bare engine          : {r.ratio:.3f}  (target >= 0.9)")
    typer.echo(f"ratio to the loop's own physics   : {r.ratio_same_physics:.3f}  (what is lost between control steps)")
    fp32, bf16 = r.update_s["fp32"], r.update_s["bf16"]
    typer.echo(f"one PPO update on the same batch: fp32 {fp32:.2f} s, bf16 autocast {bf16:.2f} s ({fp32 / bf16:.2f}x)")
    total = sum(r.parts.values())
    typer.echo("one env step with the policy, by part (an extra, instrumented repetition):")
    for part, seconds in r.parts.items():
        beside = f"  (the bare engine in the same steps: {r.bare_s_in_parts * 1e6:.1f} us)" if part == "physics" else ""
        typer.echo(f"  {part:<12} {seconds * 1e6:8.1f} us per robot  {100 * seconds / total:5.1f} %{beside}")
    typer.echo(
        f"PPO iteration ({horizon} steps x {num_envs} robots, {r.iterations} timed): "
        f"simulation {r.collection_s_per_iteration:.2f} s + learning {r.learning_s_per_iteration:.2f} s"
    )


@bench_app.command("engines")
@user_errors
def engines(
    robots: Annotated[int, typer.Option(min=1, max=MAX_ENVS, help="Robots stepped together (every engine).")] = 16,
    steps: Annotated[int, typer.Option(min=1, help="Physics steps per robot (400 Hz: 0.5 s at 200).")] = 200,
    cuda_robots: Annotated[
        list[int] | None,
        typer.Option("--cuda-robots", help="Robots for the CUDA rows (repeatable; default 1024, 4096, 8192)."),
    ] = None,
    falls: Annotated[int, typer.Option(min=1, max=1024, help="Impact states compared between the engines.")] = 16,
) -> None:
    """Physics steps/s of the same free falls on C MuJoCo (all CPUs), MuJoCo Warp on its CPU device
    and on CUDA where present; and the warp engine's float32 sensor readings against C MuJoCo's from
    the same impact states (max abs and relative differences).

    Example: ballbot-lab bench engines --robots 16 --steps 200
    """
    require("warp")
    from ballbot_lab.bench.engines import agreement, speed, warp_devices

    check_robots("--robots", robots)
    devices = warp_devices()
    rows = [speed("mujoco", "cpu", robots, steps)]
    rows.append(speed("warp", "cpu", robots, steps))
    if "cuda:0" in devices:
        rows += [speed("warp", "cuda:0", n, steps) for n in cuda_robots or [1024, 4096, 8192]]
    typer.echo(f"{'engine':<8} {'device':<16} {'robots':>7} {'steps':>6} {'physics steps/s':>16} {'vs C MuJoCo':>12}")
    for r in rows:
        typer.echo(
            f"{r.engine:<8} {r.device:<16} {r.robots:7d} {r.steps:6d} {r.steps_per_s:16,.0f} "
            f"{r.steps_per_s / rows[0].steps_per_s:11.3f}x"
        )
    if "cuda:0" not in devices:
        typer.echo("no CUDA device here: the CUDA rows are not measured")
    for device in devices:
        found, same_contacts = agreement(device, falls)
        typer.echo(f"warp ({device}) vs C MuJoCo from {falls} impact states (float32 vs float64):")
        for a in found:
            typer.echo(
                f"  {a.quantity:<28} max |diff| {a.max_abs:10.3g} {a.unit:<6} of max {a.max_ref:10.4g}"
                f"  ({a.relative:.1e})"
            )
        typer.echo(f"  contacts per world           {'equal in every world' if same_contacts else 'DIFFER'}")


@bench_app.command("executors")
@user_errors
def executors(
    sweep: Annotated[str, typer.Argument(help="Sweep file to run under each executor.")] = "sweeps/freefall.toml",
    executor: Annotated[
        list[str] | None,
        typer.Option("--executor", help="Executor to compare with local (repeatable; default ray and slurm-local)."),
    ] = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", min=1, help="Runs at once, for every executor.")] = 2,
    pg: Annotated[
        str | None,
        typer.Option(
            "--pg", help="PostgreSQL server URL: each executor gets a new database there (default: SQLite files)."
        ),
    ] = None,
) -> None:
    """Wall time of a whole sweep under each executor against the local one, and whether every
    executor stored the same numbers (each from scratch, into a temporary database).

    Example: ballbot-lab bench executors sweeps/freefall.toml --jobs 2
    """
    from pathlib import Path

    from ballbot_lab.bench.executors import bench_executors
    from ballbot_lab.dispatch.executors import EXECUTORS
    from ballbot_lab.sweep import load_sweep

    names = ("local", *(executor or ("ray", "slurm-local")))
    for name in names:  # before the local baseline runs the whole sweep
        if name not in EXECUTORS:
            raise UserError(f"--executor {name!r}: choose one of {', '.join(EXECUTORS)}{closest(name, EXECUTORS)}")
    load_sweep(Path(sweep))
    rows = bench_executors(Path(sweep), names, jobs=jobs, pg_server=pg)
    typer.echo(f"{sweep}: {rows[0].runs} runs, {jobs} at once, {'PostgreSQL' if pg else 'SQLite'}")
    for r in rows:
        typer.echo(
            f"{r.executor:<12} {r.seconds:8.1f} s  ratio {r.ratio:5.2f}  done {r.done}/{r.runs}  "
            f"metrics {'identical to local' if r.identical else 'DIFFER from local'}"
        )
