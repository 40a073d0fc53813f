"""Train a chapter 3 policy with rsl-rl's OnPolicyRunner; resume, export, load (docs/training.md).

Layout of a training directory `run_dir`:

    tb/                     TensorBoard event files (rsl-rl's logger)
    checkpoints/model_<n>.pt    runner state after n completed iterations (every save_interval, and the last)
    checkpoints/model_<n>.json  the spec it belongs to and the curve rows of iterations 0 .. n-1
    checkpoints/policy.pt       deterministic policy, TorchScript (obs (n, 52) float32 -> actions (n, 14);
                                18 -> 3 balancing)
    checkpoints/policy.onnx     the same in ONNX (opset 18, one file, dynamic batch; input "obs", output "actions")

A checkpoint counts once its `.json` is written (after the `.pt`), so an interruption while saving
leaves the previous checkpoint as the one to resume from.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import io
import json
import logging
import os
import re
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ballbot_lab.core.errors import UserError
from ballbot_lab.envs.fall_task import FallTask
from ballbot_lab.rl.config import TrainSpec, learning_rate_at, rsl_rl_config, schedule
from ballbot_lab.rl.vecenv import FallVecEnv
from ballbot_lab.spec import spec_to_dict

CHECKPOINTS = "checkpoints"
TENSORBOARD = "tb"
TORCHSCRIPT = "policy.pt"
ONNX = "policy.onnx"
_CHECKPOINT = re.compile(r"model_(\d+)\.json")


@dataclass(frozen=True)
class TrainResult:
    """What a finished training left in its directory, and its history.

    `curves` rows are (key, iteration, value) for every iteration 0 .. iterations-1, those of an
    interrupted earlier session included. Keys: `reward/mean` (reward per robot and control step),
    `reward/<term>`, `episode/return`, `episode/length` (control steps), `episode/max_fz` (N; means
    over the episodes that ended in the iteration, absent when none did; flagged ones left out of
    max_fz), `episode/count`, `episode/flagged`, `episode/time_outs`, `time/collection_s`,
    `time/learning_s`, `learning_rate`, `loss/value`, `loss/surrogate`, `loss/entropy`,
    `policy/action_std`. `wall_s`, `sim_s` (rollout collection: simulation and policy sampling) and
    `learn_s` (PPO updates) are totals over the whole training, across resumed sessions.
    """

    checkpoint: Path
    torchscript: Path
    onnx: Path
    iterations: int
    curves: list[tuple[str, int, float]]
    wall_s: float
    sim_s: float
    learn_s: float


@dataclass(frozen=True)
class _Found:
    path: Path
    iterations: int
    state: dict[str, Any]


def train(
    spec: TrainSpec,
    run_dir: Path,
    *,
    nthread: int = 0,
    on_iteration: Callable[[int, dict[str, float]], None] | None = None,
    progress: bool = False,
    task_factory: Callable[..., FallTask] | None = None,
    env_factory: Callable[..., Any] | None = None,
) -> TrainResult:
    """Train `spec`'s PPO policy in `run_dir` for `spec.ppo.iterations` iterations.

    If `run_dir` holds checkpoints of the same training (the same spec up to `ppo.total_steps`,
    `ppo.save_interval` and `eval`), the latest one with at most `spec.ppo.iterations` iterations
    is loaded and only the remaining iterations run; a run_dir holding another spec's training is
    refused (UserError). nthread: MuJoCo threads (0: all CPUs). on_iteration(it, values) is called
    after each iteration (0-based) with that iteration's curve values. progress: print rsl-rl's
    per-iteration report (and its model summary) to stdout; off, rsl-rl prints nothing.
    task_factory(spec, num_envs, nthread=, seed=): the task to train on (default `FallTask`; chapter
    4 passes its `Ch4FallTask`). env_factory(spec, num_envs, nthread=, seed=): instead, the whole
    rsl-rl VecEnv (with a `pop_stats()`), for tasks that are not falls (chapter 5's balancing).
    """
    start = time.perf_counter()
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / CHECKPOINTS
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    total = spec.ppo.iterations
    key = _resume_key(spec)
    found = _latest_checkpoint(ckpt_dir, key, total)
    done = found.iterations if found else 0
    history: dict[str, Any] = found.state if found else {"curves": [], "wall_s": 0.0, "sim_s": 0.0, "learn_s": 0.0}
    wall0 = history["wall_s"]
    torchscript, onnx = ckpt_dir / TORCHSCRIPT, ckpt_dir / ONNX

    threads = torch.get_num_threads()
    torch.set_num_threads(_torch_threads())
    try:
        seed = _stream_seed(spec.seed, done)
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)
        if env_factory is None:
            # without an env_factory the spec is a fall task's (PolicySpec or Ch4PolicySpec)
            make_task: Callable[..., FallTask] = FallTask if task_factory is None else task_factory
            env = FallVecEnv(make_task(spec, spec.ppo.num_envs, nthread=nthread, seed=seed))
        else:
            env = env_factory(spec, spec.ppo.num_envs, nthread=nthread, seed=seed)
        with _quiet(progress):
            runner = _new_runner(_train_runner_class(), spec, env, run_dir / TENSORBOARD)
        if found:
            runner.load(str(found.path.with_suffix(".pt")), map_location="cpu")
        runner.current_learning_iteration = done
        set_rate = schedule(spec) != "adaptive"  # fixed or linear: rsl-rl leaves the rate to us
        if set_rate:
            _set_learning_rate(runner, learning_rate_at(spec, done))

        def on_log(**kw: Any) -> None:
            with _quiet(progress):
                log(**kw)
            it = kw["it"]
            values = env.pop_stats()
            values["time/collection_s"] = float(kw["collect_time"])
            values["time/learning_s"] = float(kw["learn_time"])
            values["learning_rate"] = float(kw["learning_rate"])
            values.update({f"loss/{name}": float(v) for name, v in kw["loss_dict"].items()})
            values["policy/action_std"] = float(kw["action_std"].detach().mean())
            history["curves"] += [(name, it, float(v)) for name, v in values.items()]
            history["sim_s"] += values["time/collection_s"]
            history["learn_s"] += values["time/learning_s"]
            n = it + 1
            runner.current_learning_iteration = n  # stored as the checkpoint's "iter": iterations done
            if set_rate:
                _set_learning_rate(runner, learning_rate_at(spec, n))
            if n % spec.ppo.save_interval == 0 or n == total:
                history["wall_s"] = wall0 + time.perf_counter() - start
                _write_checkpoint(runner, ckpt_dir, n, key, history)
            if on_iteration is not None:
                on_iteration(it, values)

        log = runner.logger.log
        runner.logger.log = on_log
        if done < total:
            torchscript.unlink(missing_ok=True)  # a shorter training's policy, stale from now on
            onnx.unlink(missing_ok=True)
            try:
                runner.learn(total - done, init_at_random_ep_len=getattr(env, "stagger_episodes", False))
            finally:
                if runner.logger.writer is not None:
                    runner.logger.writer.close()
                with contextlib.suppress(OSError):
                    (run_dir / TENSORBOARD / "git").rmdir()  # rsl-rl's git-diff folder, left empty
        with _quiet(progress), _jit_deprecation_ignored():
            runner.export_policy_to_jit(str(ckpt_dir), TORCHSCRIPT)
            _export_onnx(runner.alg.get_policy(), onnx)
    finally:
        torch.set_num_threads(threads)
    wall_s = wall0 + time.perf_counter() - start
    return TrainResult(
        checkpoint=ckpt_dir / f"model_{total}.pt",
        torchscript=torchscript,
        onnx=onnx,
        iterations=total,
        curves=[tuple(row) for row in history["curves"]],
        wall_s=wall_s,
        sim_s=history["sim_s"],
        learn_s=history["learn_s"],
    )


def load_policy(run_dir: Path) -> Callable[[np.ndarray], np.ndarray]:
    """The trained deterministic policy of `run_dir` (its TorchScript export): obs (n, 52) (52 + k
    with a chapter 4 cluster id; 18 for balancing) -> actions (n, 14) (3 for balancing) float64, the
    Gaussian's mean (not clipped; the task clips to [-1, 1])."""
    path = Path(run_dir) / CHECKPOINTS / TORCHSCRIPT
    if not path.is_file():
        raise FileNotFoundError(f"no exported policy at {path}: train the run first")
    with _jit_deprecation_ignored():
        module = torch.jit.load(str(path), map_location="cpu")
    module.eval()

    def policy(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.atleast_2d(np.asarray(obs, dtype=np.float32)))
        with torch.inference_mode():
            return module(x).numpy().astype(np.float64).reshape(len(x), -1)

    return policy


def make_runner(spec: TrainSpec, env: FallVecEnv, log_dir: Path | None = None) -> Any:
    """A plain `rsl_rl.runners.OnPolicyRunner` for `spec` on `env` (CPU), configured by
    `rsl_rl_config` (deep-copied), without rsl-rl's git-diff logging."""
    return _new_runner(_import_runner(), spec, env, log_dir)


# ---------------------------------------------------------------------- internals
def _set_learning_rate(runner: Any, rate: float) -> None:
    """The rate of rsl-rl's next PPO update (its optimizer's, and the one it logs)."""
    runner.alg.learning_rate = rate
    for group in runner.alg.optimizer.param_groups:
        group["lr"] = rate


def _import_runner() -> type:
    # rsl_rl.runners imports GitPython, which raises at import without a git binary unless told to be quiet
    os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")
    from rsl_rl.runners import OnPolicyRunner

    return OnPolicyRunner


@functools.cache
def _train_runner_class() -> type:
    base = _import_runner()

    class TrainRunner(base):  # type: ignore[misc, valid-type]
        """learn()'s own saves (after iterations 1, save_interval + 1, ... into the TensorBoard folder)
        are skipped: train() checkpoints after every save_interval-th iteration itself."""

        def save(self, path: str, infos: dict | None = None) -> None:
            pass

        def checkpoint(self, path: str, infos: dict | None = None) -> None:
            super().save(path, infos)

    return TrainRunner


def _new_runner(cls: type, spec: TrainSpec, env: FallVecEnv, log_dir: Path | None) -> Any:
    runner = cls(
        env, copy.deepcopy(rsl_rl_config(spec)), log_dir=None if log_dir is None else str(log_dir), device="cpu"
    )
    runner.logger.git_status_repos.clear()  # rsl-rl would write a diff of every repo it finds into log_dir/git
    return runner


def _export_onnx(policy: Any, path: Path) -> None:
    """rsl-rl's ONNX export (`export_policy_to_onnx`) made self-contained: one file (no
    `.onnx.data` beside it) and a dynamic batch dimension; the exporter's chatter silenced."""
    # rsl-rl-lib 5.5.1 takes a `verbose` flag here, 5.5.2 none
    kwargs = {"verbose": False} if "verbose" in inspect.signature(policy.as_onnx).parameters else {}
    model = policy.as_onnx(**kwargs).to("cpu").eval()
    tmp = path.with_name(path.name + ".tmp")
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)  # "torchvision is not installed. Skipping torchvision::nms" ...
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            torch.onnx.export(
                model,
                (torch.zeros(2, model.input_size),),
                str(tmp),
                input_names=model.input_names,
                output_names=model.output_names,
                opset_version=18,
                external_data=False,
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                verbose=False,
            )
    finally:
        registration.setLevel(level)
    os.replace(tmp, path)


def _write_checkpoint(runner: Any, ckpt_dir: Path, n: int, key: dict, history: dict[str, Any]) -> None:
    pt, meta = ckpt_dir / f"model_{n}.pt", ckpt_dir / f"model_{n}.json"
    tmp = pt.with_name(pt.name + ".tmp")
    runner.checkpoint(str(tmp), infos={"iterations": n})
    os.replace(tmp, pt)
    state = {"format": 1, "iterations": n, "spec": key, **history}
    tmp = meta.with_name(meta.name + ".tmp")
    tmp.write_text(json.dumps(state, separators=(",", ":")))
    os.replace(tmp, meta)


def _latest_checkpoint(ckpt_dir: Path, key: dict, total: int) -> _Found | None:
    """The complete checkpoint with the most iterations <= total; UserError if one is another spec's."""
    best: _Found | None = None
    for meta in ckpt_dir.glob("model_*.json"):
        m = _CHECKPOINT.fullmatch(meta.name)
        if not m or not meta.with_suffix(".pt").is_file():
            continue
        state = json.loads(meta.read_text())
        if state.get("spec") != key:
            raise UserError(
                f"{ckpt_dir} holds checkpoints of another training ({meta.name}); "
                "use another run directory or remove it"
            )
        n = int(m.group(1))
        if n <= total and (best is None or n > best.iterations):
            best = _Found(meta, n, {k: state[k] for k in ("curves", "wall_s", "sim_s", "learn_s")})
    return best


def _resume_key(spec: TrainSpec) -> dict:
    """What a checkpoint must share with the spec that resumes it (as JSON data)."""
    data = spec_to_dict(spec)
    del data["ppo"]["total_steps"], data["ppo"]["save_interval"]
    data.pop("eval", None)  # a chapter 4 spec has no eval section
    return json.loads(json.dumps(data))


def _stream_seed(seed: int, done: int) -> int:
    """Seed of torch, numpy and the falls: `seed` for a fresh training, a stream of (seed, done) for
    a resumed one (so it does not replay the first iterations' falls and noise)."""
    if done == 0:
        return seed
    return int(np.random.SeedSequence([seed, done]).generate_state(1)[0])


def _torch_threads() -> int:
    """Torch threads for the PPO update (MuJoCo's threads are idle then): the CPUs this process may
    use, at most 8 (a (256, 128, 64) MLP gains nothing beyond)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))


@contextlib.contextmanager
def _jit_deprecation_ignored() -> Iterator[None]:
    """torch 2.13 deprecates torch.jit.script / torch.jit.load (still working); the TorchScript
    file is the export rsl-rl and its users expect, so the warning is silenced here only."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        yield


@contextlib.contextmanager
def _quiet(progress: bool) -> Iterator[None]:
    if progress:
        yield
    else:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
