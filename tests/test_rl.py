"""rsl-rl wiring: the VecEnv contract, the runner config, a tiny training, determinism, resume, exports."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx.reference import ReferenceEvaluator
from tensordict import TensorDict

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec
from ballbot_lab.falls.rewards import TERMS
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.falls.task import FallTask
from ballbot_lab.falls.vecenv import FallVecEnv, fall_env
from ballbot_lab.rl.config import rsl_rl_config
from ballbot_lab.rl.spec import PPOSpec
from ballbot_lab.rl.train import load_policy, make_runner, train

TINY = PPOSpec(num_envs=16, horizon=8, minibatch_size=32, hidden=(32, 32), total_steps=16 * 8 * 3, save_interval=2)
SPEC = PolicySpec(sim=SimSpec(sim_hz=200.0, control_hz=12.5), ppo=TINY)
PER_ITERATION = [
    "reward/mean",
    *(f"reward/{t}" for t in TERMS),
    "episode/count",
    "time/collection_s",
    "time/learning_s",
    "learning_rate",
    "loss/value",
    "loss/surrogate",
    "loss/entropy",
    "policy/action_std",
]


def with_iterations(spec: PolicySpec, iterations: int, **ppo) -> PolicySpec:
    p = spec.ppo
    return dataclasses.replace(spec, ppo=dataclasses.replace(p, total_steps=p.num_envs * p.horizon * iterations, **ppo))


def actor_weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=False)["actor_state_dict"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("train")
    seen: list[int] = []
    result = train(SPEC, run_dir, nthread=1, env_factory=fall_env, on_iteration=lambda it, values: seen.append(it))
    return run_dir, result, seen


# ---------------------------------------------------------------------- VecEnv
def test_vecenv_contract_and_auto_reset_on_time_out():
    spec = PolicySpec(sim=SimSpec(episode_s=0.1))  # 5 control steps at 50 Hz: every robot times out
    env = FallVecEnv(FallTask(spec, 4, nthread=1))
    assert (env.num_envs, env.num_actions, env.device, env.max_episode_length) == (4, 14, "cpu", 5)
    assert env.cfg["sim"]["episode_s"] == 0.1
    obs = env.get_observations()
    assert isinstance(obs, TensorDict) and tuple(obs.batch_size) == (4,)
    assert obs["policy"].shape == (4, 52) and obs["policy"].dtype == torch.float32
    assert torch.equal(obs["policy"], obs["critic"])
    assert env.episode_length_buf.dtype == torch.long and env.episode_length_buf.tolist() == [0] * 4

    returns = torch.zeros(4, dtype=torch.float64)
    actions = torch.full((4, 14), 0.5)
    for step in range(1, 6):
        obs, rewards, dones, extras = env.step(actions)
        assert rewards.shape == (4,) and rewards.dtype == torch.float32
        assert dones.shape == (4,) and dones.dtype == torch.long
        assert extras["time_outs"].shape == (4,) and extras["time_outs"].dtype == torch.bool
        assert set(extras["log"]) >= {f"Reward/{t}" for t in TERMS}
        returns += rewards.double()
        if step < 5:
            assert not dones.any() and not extras["time_outs"].any()
            assert env.episode_length_buf.tolist() == [step] * 4
            assert "Episode/return" not in extras["log"]
            np.testing.assert_allclose(obs["policy"][:, 38:].numpy(), 0.5)  # the previous action
    # all four timed out and were restarted: new episodes, first observations, counters at zero
    # the 5 s limit is terminal for this task (the end reward is paid there): no value bootstrap
    assert dones.tolist() == [1] * 4 and not extras["time_outs"].any()
    assert env.episode_length_buf.tolist() == [0] * 4
    assert torch.equal(obs["policy"], env.get_observations()["policy"])
    assert torch.equal(obs["policy"], torch.as_tensor(env.task.observe(), dtype=torch.float32))
    assert not obs["policy"][:, 38:].any()  # previous action reset
    log = extras["log"]
    np.testing.assert_allclose(log["Episode/return"].numpy(), returns.numpy(), rtol=1e-5)
    assert log["Episode/max_fz"].shape == (4,)
    stats = env.pop_stats()
    assert stats["episode/count"] == 4 and stats["episode/time_outs"] == 4 and stats["episode/length"] == 5
    assert stats["episode/return"] == pytest.approx(float(returns.mean()), rel=1e-5)
    assert env.pop_stats()["episode/count"] == 0  # popped

    with pytest.warns(UserWarning, match="init_at_random_ep_len"):
        env.episode_length_buf = torch.randint(0, 5, (4,))
    assert env.episode_length_buf.tolist() == [0] * 4  # physics cannot jump: ignored


def test_vecenv_resets_a_robot_that_lands():
    env = FallVecEnv(FallTask(PolicySpec(sim=SimSpec(sim_hz=200.0, control_hz=12.5)), 2, nthread=1, seed=3))
    for _ in range(env.max_episode_length):
        before = env.episode_length_buf.clone()
        _, _, dones, extras = env.step(torch.zeros(2, 14))
        if dones.any():
            break
    ended = dones.bool()
    assert ended.any() and not extras["time_outs"][ended].any()  # on the ground, well before 5 s
    assert (env.episode_length_buf[ended] == 0).all()
    assert (env.episode_length_buf[~ended] == before[~ended] + 1).all()
    assert (extras["log"]["Episode/max_fz"] > 100).all()  # it hit the floor


# ---------------------------------------------------------------------- config
def test_config_builds_a_runner_with_the_spec_hyperparameters():
    cfg = rsl_rl_config(SPEC)
    assert "policy" not in cfg and {"actor", "critic", "obs_groups", "algorithm"} <= set(cfg)
    assert cfg["num_steps_per_env"] == 8 and cfg["save_interval"] == 2
    alg = cfg["algorithm"]
    assert alg["desired_kl"] == SPEC.ppo.kl_target and alg["schedule"] == "adaptive"
    assert (alg["num_mini_batches"], alg["num_learning_epochs"]) == (4, SPEC.ppo.epochs)
    env = FallVecEnv(FallTask(SPEC, 16, nthread=1))
    runner = make_runner(SPEC, env)
    assert rsl_rl_config(SPEC) == cfg  # make_runner works on a copy
    linear = [m for m in runner.alg.get_policy().mlp if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linear] == [32, 32, 14] and linear[0].in_features == 52
    assert any(isinstance(m, torch.nn.ELU) for m in runner.alg.get_policy().mlp)
    assert runner.alg.num_mini_batches == 4 and runner.alg.desired_kl == 0.016
    assert runner.alg.storage.num_transitions_per_env == 8


# ---------------------------------------------------------------------- training
def test_tiny_training_writes_everything_and_logs_every_iteration(trained):
    run_dir, result, seen = trained
    ckpt = run_dir / "checkpoints"
    assert result.iterations == 3 and seen == [0, 1, 2]
    assert result.checkpoint == ckpt / "model_3.pt" and result.checkpoint.is_file()
    assert (ckpt / "model_2.pt").is_file() and not (ckpt / "model_1.pt").exists()  # save_interval 2, + the last
    assert result.torchscript.is_file() and result.onnx.is_file()
    assert not list(ckpt.glob("*.data")) and not list(ckpt.glob("*.tmp"))
    assert list((run_dir / "tb").glob("events.out.tfevents.*")) and not (run_dir / "tb" / "git").exists()
    assert torch.load(result.checkpoint, weights_only=False)["iter"] == 3

    rows = {(key, it): value for key, it, value in result.curves}
    for it in range(3):
        for key in PER_ITERATION:
            assert (key, it) in rows, (key, it)
        assert rows[("reward/mean", it)] == pytest.approx(sum(rows[(f"reward/{t}", it)] for t in TERMS))
    assert any(key == "episode/max_fz" for key, _, _ in result.curves)  # falls end within 24 steps at 12.5 Hz
    assert any(key == "episode/return" for key, _, _ in result.curves)
    assert result.sim_s == pytest.approx(sum(rows[("time/collection_s", it)] for it in range(3)))
    assert result.learn_s == pytest.approx(sum(rows[("time/learning_s", it)] for it in range(3)))
    assert result.wall_s >= result.sim_s + result.learn_s

    torch.manual_seed(SPEC.seed)  # train() seeds torch the same way before building its runner
    initial = make_runner(SPEC, FallVecEnv(FallTask(SPEC, 16, nthread=1))).alg.get_policy().state_dict()
    final = actor_weights(result.checkpoint)
    assert any(not torch.equal(initial[k], final[k]) for k in initial if k.startswith("mlp."))


def test_tensorboard_tags_group_like_rsl_rl_s_own(trained):
    """The env's `extras["log"]` keys are TensorBoard tags as they stand: `Reward/<term>` and
    `Episode/...` sit in a group beside rsl-rl's `Loss/...`, `Train/...`; none begins with "/"."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir, _, _ = trained
    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {f"Reward/{t}" for t in TERMS} | {"Episode/return", "Episode/length", "Episode/max_fz"} <= tags
    assert {tag.split("/")[0] for tag in tags} <= {"Reward", "Episode", "Loss", "Policy", "Perf", "Train"}


def test_every_stored_training_key_is_documented(trained):
    from ballbot_lab.report.metric_keys import describe_key
    from ballbot_lab.rl.train import training_rows

    rows, _ = training_rows(trained[1])
    assert sorted({key for key, _, _ in rows if describe_key(key) is None}) == []


def test_same_seed_same_weights(trained, tmp_path):
    _, first, _ = trained
    again = train(SPEC, tmp_path, nthread=1, env_factory=fall_env)
    a, b = actor_weights(first.checkpoint), actor_weights(again.checkpoint)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [r for r in first.curves if not r[0].startswith("time/")] == [
        r for r in again.curves if not r[0].startswith("time/")
    ]


def test_exports_match_the_runners_inference_policy(trained):
    run_dir, result, _ = trained
    env = FallVecEnv(FallTask(SPEC, 16, nthread=1))
    runner = make_runner(SPEC, env)
    runner.load(str(result.checkpoint))
    inference = runner.get_inference_policy()
    obs = torch.randn(16, 52)
    expected = inference(TensorDict({"policy": obs, "critic": obs}, batch_size=[16])).detach().numpy()
    actions = load_policy(run_dir)(obs.numpy().astype(np.float64))
    assert actions.shape == (16, 14)
    np.testing.assert_allclose(actions, expected, rtol=1e-5, atol=1e-6)
    model = onnx.load(str(result.onnx))
    onnx.checker.check_model(model)
    (onnx_actions,) = ReferenceEvaluator(model).run(None, {"obs": obs.numpy()[:5]})
    np.testing.assert_allclose(onnx_actions, expected[:5], rtol=1e-4, atol=1e-5)


def test_interrupted_training_resumes_from_the_last_checkpoint(tmp_path):
    base = with_iterations(SPEC, 2, save_interval=1)
    first = train(base, tmp_path, nthread=1, env_factory=fall_env)
    meta = json.loads((tmp_path / "checkpoints" / "model_2.json").read_text())
    assert meta["iterations"] == 2 and len(meta["curves"]) == len(first.curves)

    longer = with_iterations(SPEC, 4, save_interval=1)
    seen: list[int] = []
    second = train(longer, tmp_path, nthread=1, env_factory=fall_env, on_iteration=lambda it, v: seen.append(it))
    assert seen == [2, 3] and second.iterations == 4
    assert second.curves[: len(first.curves)] == first.curves
    assert sorted({it for _, it, _ in second.curves}) == [0, 1, 2, 3]
    assert torch.load(second.checkpoint, weights_only=False)["iter"] == 4
    assert second.sim_s > first.sim_s

    # an interruption after iteration 3's checkpoint: the final artifacts are missing
    for name in ("model_4.pt", "model_4.json", "policy.pt", "policy.onnx"):
        (tmp_path / "checkpoints" / name).unlink()
    seen.clear()
    third = train(longer, tmp_path, nthread=1, env_factory=fall_env, on_iteration=lambda it, v: seen.append(it))
    assert seen == [3] and third.torchscript.is_file() and third.checkpoint.is_file()
    assert sorted({it for _, it, _ in third.curves}) == [0, 1, 2, 3]

    seen.clear()
    done = train(longer, tmp_path, nthread=1, env_factory=fall_env, on_iteration=lambda it, v: seen.append(it))
    assert seen == [] and done.curves == third.curves  # already complete: nothing to train

    with pytest.raises(UserError, match="another training"):
        train(dataclasses.replace(longer, seed=1), tmp_path, nthread=1, env_factory=fall_env)


def test_train_does_not_change_torch_threads(tmp_path):
    threads = torch.get_num_threads()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and emits no warnings of its own
        train(with_iterations(SPEC, 1), tmp_path, nthread=1, env_factory=fall_env)
    assert torch.get_num_threads() == threads


def test_the_robots_step_on_the_collection_threads_and_the_update_on_the_cpus(tmp_path, monkeypatch):
    from rsl_rl.algorithms import PPO

    from ballbot_lab.rl import train as train_module

    seen: dict[str, list[int]] = {"update": [], "iteration": []}
    update = PPO.update

    def counted(self, *args, **kwargs):
        seen["update"].append(torch.get_num_threads())
        return update(self, *args, **kwargs)

    monkeypatch.setattr(PPO, "update", counted)
    monkeypatch.setattr(train_module, "update_threads", lambda: 3)
    outer = torch.get_num_threads()
    train(
        with_iterations(SPEC, 2),
        tmp_path,
        nthread=1,
        env_factory=fall_env,
        on_iteration=lambda it, values: seen["iteration"].append(torch.get_num_threads()),
    )
    assert seen == {"update": [3, 3], "iteration": [train_module.COLLECTION_THREADS] * 2}
    assert torch.get_num_threads() == outer


def test_a_training_does_not_depend_on_the_collection_threads(tmp_path, monkeypatch):
    """The torch threads a training's robots step on change its speed only: at 64 robots the
    policy's samples, the rewards, the weights and the curves are the same on 1 or 2 (but the logged
    mean action std, a float32 mean summed in another order). (Batches of 5-7 and 9-11 rows take
    another kernel on 2 threads, docs/training.md.)"""
    from ballbot_lab.rl import train as train_module

    spec = with_iterations(dataclasses.replace(SPEC, ppo=dataclasses.replace(TINY, num_envs=64, minibatch_size=128)), 2)
    results = []
    for threads in (1, 2):
        monkeypatch.setattr(train_module, "COLLECTION_THREADS", threads)
        results.append(train(spec, tmp_path / str(threads), nthread=1, env_factory=fall_env))
    one, two = results
    curves = [[row for row in r.curves if not row[0].startswith(("time/", "policy/action_std"))] for r in results]
    assert curves[0] == curves[1] and len(curves[0]) > 20
    for name, weights in actor_weights(one.checkpoint).items():
        assert torch.equal(weights, actor_weights(two.checkpoint)[name]), name


def test_the_bench_profile_splits_a_step_into_its_parts_and_puts_everything_back():
    from ballbot_lab.bench.train import PARTS, profile_parts
    from ballbot_lab.falls import task as task_module

    env = FallVecEnv(FallTask(SPEC, 4, nthread=1, seed=0))
    fold, observe = task_module.fold_chunk, env.task.observe
    rng = np.random.default_rng(0)
    states = [env.task.draw_state(rng, "along") for _ in range(4)]
    parts = profile_parts(env, lambda obs: torch.zeros(4, 14), states, steps=3)
    assert list(parts) == list(PARTS) and all(v >= 0 for k, v in parts.items() if k != "other")
    assert parts["physics"] > 0 and parts["policy"] > 0
    assert task_module.fold_chunk is fold and env.task.observe == observe and type(env.task.sim).__name__ != "_Timed"


def test_the_bench_twin_replays_the_loops_own_physics_exactly():
    """`bench train`'s same-physics baseline: a twin simulator given the loop's simulator calls of
    each env step (the resets of finished falls, the arm targets) ends bit-identical to the loop's,
    and the task keeps its own simulator after."""
    from ballbot_lab.bench.train import lockstep
    from ballbot_lab.engines.cpu import BatchSimulator

    env = FallVecEnv(FallTask(SPEC, 4, nthread=1, seed=0))
    sim = env.task.sim
    rng = np.random.default_rng(0)
    states = [env.task.draw_state(rng, "along") for _ in range(4)]
    twin = BatchSimulator(env.task.fm.model, 4, nthread=1)
    moves = torch.Generator().manual_seed(0)
    _, loop_s, twin_s = lockstep(env, lambda obs: torch.rand(4, 14, generator=moves) * 2 - 1, states, 40, twin=twin)
    assert env.task.sim is sim and loop_s > 0 and twin_s > 0
    assert (env.task.control_steps < 40).any()  # falls ended and restarted on the way
    ids = np.arange(4)
    for field in ("qpos", "qvel", "ctrl"):
        np.testing.assert_array_equal(twin.get(field, ids), sim.get(field, ids), err_msg=field)


def test_a_bf16_update_stays_finite_and_close_to_fp32_on_the_same_batch():
    from ballbot_lab.bench.train import collect_batch, update_on_copy

    torch.manual_seed(0)
    runner = make_runner(SPEC, FallVecEnv(FallTask(SPEC, 16, nthread=1, seed=0)))
    collect_batch(runner)
    before = {k: v.clone() for k, v in runner.alg.get_policy().state_dict().items()}
    fp32, _ = update_on_copy(runner, bf16=False)
    bf16, _ = update_on_copy(runner, bf16=True)
    again, _ = update_on_copy(runner, bf16=False)
    assert again == fp32  # the copies leave the runner as it was: the same update twice
    assert all(torch.equal(v, runner.alg.get_policy().state_dict()[k]) for k, v in before.items())
    assert set(bf16) == set(fp32) and all(np.isfinite(list(bf16.values())))
    assert bf16["value"] == pytest.approx(fp32["value"], rel=0.05)
    assert bf16["entropy"] == pytest.approx(fp32["entropy"], rel=0.01)
    assert abs(bf16["surrogate"] - fp32["surrogate"]) < 0.05 * max(1e-3, abs(fp32["surrogate"])) + 5e-3


def test_ppo_bf16_at_its_default_leaves_run_ids_alone_and_trains_when_set(tmp_path):
    from ballbot_lab.core.spec import canonical_json, run_id

    assert "bf16" not in canonical_json(SPEC)  # added later: runs stored before it keep their ids
    on = dataclasses.replace(SPEC, ppo=dataclasses.replace(SPEC.ppo, bf16=True))
    assert '"bf16":true' in canonical_json(on) and run_id(on) != run_id(SPEC)
    result = train(with_iterations(on, 1), tmp_path, nthread=1, env_factory=fall_env)
    assert all(np.isfinite(v) for key, _, v in result.curves if key.startswith("loss/"))


def test_a_linear_learning_rate_schedule_for_a_fall_policy(tmp_path):
    spec = with_iterations(SPEC, 4, schedule="linear", learning_rate=1e-3)
    assert rsl_rl_config(spec)["algorithm"]["schedule"] == "fixed"  # rsl-rl leaves the rate to the trainer
    assert rsl_rl_config(SPEC)["algorithm"]["schedule"] == "adaptive"  # the default, as every stored run
    curves = train(spec, tmp_path / "linear", nthread=1, env_factory=fall_env).curves
    rates = [v for name, _, v in sorted(curves, key=lambda row: row[1]) if name == "learning_rate"]
    assert rates == pytest.approx([1e-3, 7.5e-4, 5e-4, 2.5e-4])
    with pytest.raises(UserError, match=r"ppo.schedule = 'linar': choose one of adaptive, fixed, linear"):
        dataclasses.replace(SPEC, ppo=dataclasses.replace(SPEC.ppo, schedule="linar")).validate()
