"""Train a policy (chapters 3-5) with rsl-rl's OnPolicyRunner; resume, export, load (docs/training.md).

Layout of a training directory `run_dir`:

    tb/                     TensorBoard event files (rsl-rl's logger)
    checkpoints/model_<n>.pt    runner state after n completed iterations (every save_interval, and the last)
    checkpoints/model_<n>.json  the spec it belongs to and the curve rows of iterations 0 .. n-1
    checkpoints/policy.pt       deterministic policy, TorchScript (obs (n, 52) float32 -> actions (n, 14);
                                18 -> 3 balancing)
    checkpoints/policy.onnx     the same in ONNX (opset 18, one file, dynamic batch; input "obs", output "actions")
    checkpoints/best_<n>.pt     with a validation: the policy's weights after iteration n, each time the
                                validation score rose (the resumed history names the best one)
    checkpoints/policy_best.pt, policy_best.onnx   the exports of the best-scoring policy
    prune.json                  written by `tune` before a trial's run starts (`rl.pruning`): after each
                                validation the training asks Optuna's median pruner, and stops where told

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
from tensordict import TensorDict

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import Artifact
from ballbot_lab.core.spec import spec_to_dict
from ballbot_lab.rl import pruning
from ballbot_lab.rl.config import (
    BEST_POLICY_ARTIFACT,
    POLICY_ARTIFACT,
    TrainSpec,
    learning_rate_at,
    rsl_rl_config,
    schedule,
)

CHECKPOINTS = "checkpoints"
TENSORBOARD = "tb"
TORCHSCRIPT = "policy.pt"
ONNX = "policy.onnx"
BEST_TORCHSCRIPT = "policy_best.pt"
BEST_ONNX = "policy_best.onnx"
_CHECKPOINT = re.compile(r"model_(\d+)\.json")


@dataclass(frozen=True)
class Validation:
    """A score of the deterministic policy measured during training: `measure(policy)` (policy:
    obs (n, d) float -> actions (n, a)) every `every` iterations and after the last; higher is
    better. Its values are the curve `key`; the best-scoring policy is kept and exported."""

    every: int
    measure: Callable[[Callable[[np.ndarray], np.ndarray]], float]
    key: str = "validation/score"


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
    best: tuple[int, float] | None = None
    """With a validation: (iterations done, score) of the best-scoring policy, whose exports are
    `best_torchscript` and `best_onnx`."""
    best_torchscript: Path | None = None
    best_onnx: Path | None = None
    pruned_at: int | None = None
    """Where the study's median pruner stopped the training (`prune.json`): the curve step (0-based
    iteration) of the validation it fell behind at; `iterations` is then the iterations done when it
    stopped (that step + 1, fewer than the spec's)."""


@dataclass(frozen=True)
class _Found:
    path: Path
    iterations: int
    state: dict[str, Any]


@dataclass
class _Session:
    """One call of `train`: what it resumes and the history it extends (what its checkpoints store).

    `history` holds `curves` (rows of every iteration done so far) and the totals `wall_s`, `sim_s`,
    `learn_s`; `wall0` is `wall_s` as the resumed checkpoint left it, `start` this call's start."""

    spec: TrainSpec
    ckpt_dir: Path
    key: dict
    resume_from: Path | None
    """The runner state (`model_<done>.pt`) to load, None for a fresh training."""
    done: int
    history: dict[str, Any]
    wall0: float
    start: float
    progress: bool
    on_iteration: Callable[[int, dict[str, float]], None] | None
    validation: Validation | None = None
    pruner: pruning.Pruner | None = None
    pruned_at: int | None = None
    """The curve step the pruner stopped the training at, once it has."""
    stopped: int | None = None
    """The iterations done when it stopped."""

    @property
    def total(self) -> int:
        return self.spec.ppo.iterations

    @property
    def end(self) -> int:
        """Iterations the training has when it ends: the spec's, or fewer where it was pruned."""
        return self.total if self.stopped is None else self.stopped

    def prune_check(self, it: int, score: float) -> None:
        """Ask the pruner about a validation at curve step `it`; where it says stop, stop there."""
        if self.pruner is not None and self.stopped is None and self.pruner.should_stop(it, score):
            self.pruned_at, self.stopped = it, max(it + 1, self.done)

    @property
    def sets_rate(self) -> bool:
        """Fixed or linear schedule: rsl-rl leaves the learning rate to us."""
        return schedule(self.spec) != "adaptive"

    def wall_s(self) -> float:
        return self.wall0 + time.perf_counter() - self.start

    def record(self, it: int, values: dict[str, float]) -> None:
        """Iteration `it`'s curve values into the history."""
        self.history["curves"] += [(name, it, float(v)) for name, v in values.items()]
        self.history["sim_s"] += values["time/collection_s"]
        self.history["learn_s"] += values["time/learning_s"]

    def checkpoint_due(self, n: int) -> bool:
        """After n completed iterations: every save_interval-th, and the last."""
        return n % self.spec.ppo.save_interval == 0 or n == self.total

    def validation_due(self, n: int) -> bool:
        """After n completed iterations: every validation.every-th, and the last."""
        v = self.validation
        return v is not None and v.every > 0 and (n % v.every == 0 or n == self.total)

    @property
    def best(self) -> tuple[int, float] | None:
        """(iterations, score) of the best validation so far (kept in the history)."""
        best = self.history.get("best")
        return None if best is None else (int(best[0]), float(best[1]))


def train(
    spec: TrainSpec,
    run_dir: Path,
    *,
    nthread: int = 0,
    on_iteration: Callable[[int, dict[str, float]], None] | None = None,
    progress: bool = False,
    env_factory: Callable[..., Any],
    validation: Validation | None = None,
) -> TrainResult:
    """Train `spec`'s PPO policy in `run_dir` for `spec.ppo.iterations` iterations.

    If `run_dir` holds checkpoints of the same training (the same spec up to `ppo.total_steps`,
    `ppo.save_interval` and `eval`), the latest one with at most `spec.ppo.iterations` iterations
    is loaded and only the remaining iterations run; a run_dir holding another spec's training is
    refused (UserError). nthread: MuJoCo threads (0: all CPUs). on_iteration(it, values) is called
    after each iteration (0-based) with that iteration's curve values. progress: print rsl-rl's
    per-iteration report (and its model summary) to stdout; off, rsl-rl prints nothing.
    env_factory(spec, num_envs, nthread=, seed=): the rsl-rl VecEnv to train on (a `TaskVecEnv`,
    with a `pop_stats()`): `falls.vecenv.fall_env` for chapter 3, chapter 4's over its curriculum
    task, `balance.job.balance_env` for chapter 5. validation: a score of the deterministic policy
    measured every `validation.every` iterations (a curve); the best-scoring policy is exported as
    `policy_best.pt` / `.onnx` beside the last one (chapter 3's `falls.validation`). With a
    validation and a `prune.json` in `run_dir` (a `tune` trial's), the training ends at the first
    validation the median pruner stops it at, checkpointed and exported there (`pruned_at`).
    """
    run_dir = Path(run_dir)
    rule = pruning.read_rule(run_dir) if validation is not None else None
    session = _resume(spec, run_dir / CHECKPOINTS, progress=progress, on_iteration=on_iteration)
    session.validation = validation
    if rule is not None:
        session.pruner = pruning.Pruner(rule)
        # a resumed training's validations first: the pruner judges a trial by its best score so far
        assert validation is not None
        for key, it, value in session.history["curves"]:
            if key == validation.key:
                session.prune_check(int(it), float(value))
    with torch_threads(COLLECTION_THREADS):  # the PPO update takes `update_threads()` (TrainRunner.begin)
        seed = _seed_everything(spec.seed, session.done)
        env = env_factory(spec, spec.ppo.num_envs, nthread=nthread, seed=seed)
        runner = _train_runner(session, env, run_dir / TENSORBOARD)
        if session.done < session.end:
            _learn(runner, session, run_dir / TENSORBOARD)
        _export(runner, session.ckpt_dir, progress)
        if session.best is not None:
            _export_best(runner, session, progress)
    return TrainResult(
        checkpoint=session.ckpt_dir / f"model_{session.end}.pt",
        torchscript=session.ckpt_dir / TORCHSCRIPT,
        onnx=session.ckpt_dir / ONNX,
        iterations=session.end,
        curves=[tuple(row) for row in session.history["curves"]],
        wall_s=session.wall_s(),
        sim_s=session.history["sim_s"],
        learn_s=session.history["learn_s"],
        best=session.best,
        best_torchscript=session.ckpt_dir / BEST_TORCHSCRIPT if session.best else None,
        best_onnx=session.ckpt_dir / BEST_ONNX if session.best else None,
        pruned_at=session.pruned_at,
    )


def _resume(
    spec: TrainSpec,
    ckpt_dir: Path,
    *,
    progress: bool,
    on_iteration: Callable[[int, dict[str, float]], None] | None,
) -> _Session:
    """This call's session: from the latest checkpoint of the same training in `ckpt_dir`, if any."""
    start = time.perf_counter()
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    key = _resume_key(spec)
    found = _latest_checkpoint(ckpt_dir, key, spec.ppo.iterations)
    history: dict[str, Any] = found.state if found else {"curves": [], "wall_s": 0.0, "sim_s": 0.0, "learn_s": 0.0}
    return _Session(
        spec=spec,
        ckpt_dir=ckpt_dir,
        key=key,
        resume_from=found.path.with_suffix(".pt") if found else None,
        done=found.iterations if found else 0,
        history=history,
        wall0=history["wall_s"],
        start=start,
        progress=progress,
        on_iteration=on_iteration,
    )


def _seed_everything(seed: int, done: int) -> int:
    """Seed torch and numpy for a training `done` iterations in; the seed the env gets too."""
    stream = _stream_seed(seed, done)
    torch.manual_seed(stream)
    np.random.seed(stream % 2**32)
    return stream


def _train_runner(session: _Session, env: Any, log_dir: Path) -> Any:
    """A `TrainRunner` on `env`, loaded from the session's checkpoint if it resumes one, hooked to it."""
    with _quiet(session.progress):
        runner = _new_runner(_train_runner_class(), session.spec, env, log_dir)
    if session.resume_from is not None:
        try:
            runner.load(str(session.resume_from), map_location="cpu")
        except Exception as exc:
            raise UserError(
                f"checkpoint {session.resume_from} cannot be loaded ({_first_sentence(exc)}): delete it and its "
                ".json to resume from an earlier one"
            ) from None
    runner.begin(session)
    return runner


def _learn(runner: Any, session: _Session, log_dir: Path) -> None:
    """The iterations still to run; the stale exports of a shorter training removed first."""
    for name in (TORCHSCRIPT, ONNX, BEST_TORCHSCRIPT, BEST_ONNX):
        (session.ckpt_dir / name).unlink(missing_ok=True)
    for stale in session.ckpt_dir.glob("best_*.pt"):  # kept by an interrupted session past the resumed point
        if int(stale.stem.removeprefix("best_")) > session.done:
            stale.unlink()
    try:
        runner.learn(session.total - session.done, init_at_random_ep_len=getattr(runner.env, "stagger_episodes", False))
    except _Pruned:
        pass
    finally:
        if runner.logger.writer is not None:
            runner.logger.writer.close()
        with contextlib.suppress(OSError):
            (log_dir / "git").rmdir()  # rsl-rl's git-diff folder, left empty


def _export(runner: Any, ckpt_dir: Path, progress: bool) -> None:
    """The deterministic policy as TorchScript and ONNX beside the checkpoints."""
    with _quiet(progress), _jit_deprecation_ignored():
        runner.export_policy_to_jit(str(ckpt_dir), TORCHSCRIPT)
        _export_onnx(runner.alg.get_policy(), ckpt_dir / ONNX)


def bf16_update(update: Callable[[], dict[str, float]], device: str = "cpu") -> Callable[[], dict[str, float]]:
    """rsl-rl's `PPO.update` with its forward passes under bfloat16 autocast (`ppo.bf16`) on
    `device`'s type (cpu or cuda)."""

    @functools.wraps(update)
    def wrapped() -> dict[str, float]:
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16):
            return update()

    return wrapped


def _export_best(runner: Any, session: _Session, progress: bool) -> None:
    """The best-scoring policy's exports: its weights loaded into the runner's policy for the export,
    the last weights put back; the weights of policies that were overtaken are removed."""
    assert session.best is not None
    n = session.best[0]
    policy = runner.alg.get_policy()
    last = copy.deepcopy(policy.state_dict())
    policy.load_state_dict(torch.load(session.ckpt_dir / f"best_{n}.pt", map_location="cpu"))
    try:
        with _quiet(progress), _jit_deprecation_ignored():
            runner.export_policy_to_jit(str(session.ckpt_dir), BEST_TORCHSCRIPT)
            _export_onnx(policy, session.ckpt_dir / BEST_ONNX)
    finally:
        policy.load_state_dict(last)
    for other in session.ckpt_dir.glob("best_*.pt"):
        if other.name != f"best_{n}.pt":
            other.unlink()


def _validate(runner: Any, session: _Session, n: int, values: dict[str, float]) -> None:
    """Score the deterministic policy after n iterations into `values`; keep its weights if best."""
    assert session.validation is not None
    policy = runner.alg.get_policy()
    runner.alg.eval_mode()
    try:

        def act(obs: np.ndarray) -> np.ndarray:
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).to(runner.device)
            with torch.inference_mode():
                out = policy(TensorDict({"policy": x, "critic": x}, batch_size=[len(x)]))
            return out.cpu().numpy().astype(np.float64)

        start = time.perf_counter()
        # on the update's threads, as before the collection had one of its own: the inference on the
        # shrinking batches of a validation's finishing falls is not bit-identical across thread
        # counts, and a score should be what measuring the exported policy again gives
        with torch_threads(update_threads()):
            score = float(session.validation.measure(act))
    finally:
        runner.alg.train_mode()
    values[session.validation.key] = score
    values["time/validation_s"] = time.perf_counter() - start
    if session.best is None or score > session.best[1]:
        torch.save(policy.state_dict(), session.ckpt_dir / f"best_{n}.pt")
        session.history["best"] = [n, score]


def _curve_values(stats: dict[str, float], kw: dict[str, Any]) -> dict[str, float]:
    """One iteration's curve values: the env's statistics, then what rsl-rl's log call reports."""
    values = dict(stats)
    values["time/collection_s"] = float(kw["collect_time"])
    values["time/learning_s"] = float(kw["learn_time"])
    values["learning_rate"] = float(kw["learning_rate"])
    values.update({f"loss/{name}": float(v) for name, v in kw["loss_dict"].items()})
    values["policy/action_std"] = float(kw["action_std"].detach().mean())
    return values


def training_rows(result: TrainResult) -> tuple[list[tuple[str, int, float]], list[Artifact]]:
    """A finished training's curves (`train/<key>`, step = iteration), totals and exported files."""
    rows = [(f"train/{key}", step, value) for key, step, value in result.curves]
    rows += [
        ("train/iterations", 0, float(result.iterations)),
        ("train/wall_s", 0, result.wall_s),
        ("train/sim_s", 0, result.sim_s),
        ("train/learn_s", 0, result.learn_s),
    ]
    exports = [
        ("checkpoint", result.checkpoint),
        (POLICY_ARTIFACT, result.torchscript),
        ("policy_onnx", result.onnx),
    ]
    if result.best is not None and result.best_torchscript and result.best_onnx:
        rows += [("train/best/iterations", 0, float(result.best[0])), ("train/best/score", 0, result.best[1])]
        exports += [(BEST_POLICY_ARTIFACT, result.best_torchscript), ("policy_best_onnx", result.best_onnx)]
    if result.pruned_at is not None:
        rows.append(("train/pruned_at", 0, float(result.pruned_at)))
    return rows, [Artifact.of(name, path) for name, path in exports]


def load_policy(run_dir: Path, checkpoint: str = "last") -> Callable[[np.ndarray], np.ndarray]:
    """The trained deterministic policy of `run_dir` (its TorchScript export; `checkpoint = "best"`:
    the best-validated one): obs (n, 52) (52 + k with a chapter 4 cluster id; 18 for balancing) ->
    actions (n, 14) (3 for balancing) float64, the Gaussian's mean (not clipped; the task clips)."""
    path = Path(run_dir) / CHECKPOINTS / (BEST_TORCHSCRIPT if checkpoint == "best" else TORCHSCRIPT)
    if not path.is_file():
        raise UserError(f"no exported policy at {path}: train the run (again) first")
    if path.stat().st_size == 0:
        raise UserError(f"the exported policy {path} is empty: train the run again")
    try:
        with _jit_deprecation_ignored():
            module = torch.jit.load(str(path), map_location="cpu")
    except Exception as exc:  # torch says why in a long RuntimeError; its first sentence is enough
        raise UserError(f"{path} is not a TorchScript policy ({_first_sentence(exc)}): train the run again") from None
    module.eval()

    def policy(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.atleast_2d(np.asarray(obs, dtype=np.float32)))
        with torch.inference_mode():
            return module(x).numpy().astype(np.float64).reshape(len(x), -1)

    return policy


def make_runner(spec: TrainSpec, env: Any, log_dir: Path | None = None) -> Any:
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
        are skipped: after `begin(session)`, each iteration's log call records the iteration into the
        session and checkpoints after every save_interval-th iteration and the last."""

        session: _Session | None = None

        def begin(self, session: _Session) -> None:
            """Continue `session` (its `done` iterations already in the loaded state) and hook the
            per-iteration log call."""
            self.session = session
            self.current_learning_iteration = session.done
            if session.sets_rate:
                _set_learning_rate(self, learning_rate_at(session.spec, session.done))
            self._report = self.logger.log
            self.logger.log = self.after_iteration
            if session.spec.ppo.bf16:
                self.alg.update = bf16_update(self.alg.update, self.device)
            self.alg.update = with_threads(self.alg.update, update_threads())

        def after_iteration(self, **kw: Any) -> None:
            """rsl-rl's log call after iteration `kw["it"]` (0-based): its report (shown with
            `progress`), the iteration's curve values into the history, the next iteration's learning
            rate, a checkpoint when due, then `on_iteration`."""
            session = self.session
            assert session is not None, "TrainRunner.begin(session) first"
            with _quiet(session.progress):
                self._report(**kw)
            it = kw["it"]
            values = _curve_values(self.env.pop_stats(), kw)
            n = it + 1
            if session.validation_due(n):
                _validate(self, session, n, values)
                session.prune_check(it, values[session.validation.key])  # type: ignore[union-attr]
            session.record(it, values)
            self.current_learning_iteration = n  # stored as the checkpoint's "iter": iterations done
            if session.sets_rate:
                _set_learning_rate(self, learning_rate_at(session.spec, n))
            if session.checkpoint_due(n) or session.stopped is not None:
                session.history["wall_s"] = session.wall_s()
                _write_checkpoint(self, session.ckpt_dir, n, session.key, session.history)
            if session.on_iteration is not None:
                session.on_iteration(it, values)
            if session.stopped is not None:
                raise _Pruned  # out of rsl-rl's loop (which closes its writer); `_learn` ends there

        def save(self, path: str, infos: dict | None = None) -> None:
            pass

        def checkpoint(self, path: str, infos: dict | None = None) -> None:
            super().save(path, infos)

    return TrainRunner


class _Pruned(Exception):
    """Raised from the iteration hook where the study's pruner stopped the training."""


def _new_runner(cls: type, spec: TrainSpec, env: Any, log_dir: Path | None) -> Any:
    runner = cls(
        env,
        copy.deepcopy(rsl_rl_config(spec)),
        log_dir=None if log_dir is None else str(log_dir),
        device=getattr(env, "device", "cpu"),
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
        try:
            state = json.loads(meta.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UserError(f"checkpoint record {meta} cannot be read ({exc}): delete it and its .pt") from None
        if not isinstance(state, dict) or any(k not in state for k in ("curves", "wall_s", "sim_s", "learn_s")):
            raise UserError(f"checkpoint record {meta} is not one of ballbot-lab's: delete it and its .pt")
        if state.get("spec") != key:
            raise UserError(
                f"{ckpt_dir} holds checkpoints of another training ({meta.name}); "
                "use another run directory or remove it"
            )
        n = int(m.group(1))
        if n <= total and (best is None or n > best.iterations):
            best = _Found(
                meta, n, {k: state[k] for k in ("curves", "wall_s", "sim_s", "learn_s", "best") if k in state}
            )
    return best


def _first_sentence(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return re.split(r"(?<=\.)\s", text, maxsplit=1)[0]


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


COLLECTION_THREADS = 1
"""torch's threads while a training's robots step (the policy's inference on the observations, the
VecEnv's tensors): with more, OpenMP's workers spin-wait after each of the inference's parallel
regions and take the cores MuJoCo's rollout starts on right after it (docs/training.md, "torch's
threads"). The PPO update, where MuJoCo is idle, and the validations get `update_threads()`."""


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch's intra-op threads set to `threads` for the block, put back after."""
    outer = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(outer)


def with_threads(update: Callable[[], dict[str, float]], threads: int) -> Callable[[], dict[str, float]]:
    """rsl-rl's `PPO.update` on `threads` torch threads, whatever the collection around it uses."""

    @functools.wraps(update)
    def wrapped() -> dict[str, float]:
        with torch_threads(threads):
            return update()

    return wrapped


def update_threads() -> int:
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
