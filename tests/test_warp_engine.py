"""The MuJoCo Warp engine against the C MuJoCo engine, on Warp's CPU device (or `--warp-device cuda`).

Tolerances are float32's: MuJoCo Warp computes in float32, C MuJoCo in float64. From the same state
the contact forces agree to 1e-5 of the peak and the contact counts exactly; over a few control steps
the trajectories stay within 1e-4 rad / m and the damage statistics within 1e-3 of their size.
(After many steps through impacts the two part, as two float64 runs with different thread counts
would not: the records are compared over short rollouts only.)

The kernels compile once per session (`warp_engine`, about a minute on a cold cache; Warp keeps them
in its kernel cache, WARP_CACHE_PATH, so later sessions load them in seconds).
"""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp", reason="the warp engine needs the gpu extra: pip install -e '.[gpu]'")

from ballbot_lab.core.arrays import host  # noqa: E402
from ballbot_lab.engines import EngineOverflow, make_simulator  # noqa: E402
from ballbot_lab.engines.base import DEVICE_ENV, RECORD, c_forward, start  # noqa: E402
from ballbot_lab.experiments import spec_from_dict  # noqa: E402
from ballbot_lab.falls import task as fall_task  # noqa: E402
from ballbot_lab.falls.spec import PolicySpec  # noqa: E402
from ballbot_lab.falls.task import OBS_DIM, FallTask  # noqa: E402
from ballbot_lab.falls.vecenv import FallVecEnv  # noqa: E402
from ballbot_lab.humanoid.engine import free_falls, tilt_state  # noqa: E402
from ballbot_lab.humanoid.model import load_fall_model  # noqa: E402
from ballbot_lab.humanoid.spec import FallInit, PhysicsSpec  # noqa: E402
from ballbot_lab.poses.grid import N_POSES, pose_of  # noqa: E402
from ballbot_lab.poses.task import Ch4FallTask  # noqa: E402

N = 8
PEAK_REL = 1e-5
"""Contact force error from one state, relative to the largest force of the set."""


@pytest.fixture(scope="session")
def warp_engine(request: pytest.FixtureRequest) -> str:
    """The device the warp tests run on, its kernels compiled (once per session)."""
    device = request.config.getoption("--warp-device")
    os.environ[DEVICE_ENV] = device
    fm = load_fall_model(PhysicsSpec())
    sim = make_simulator(fm.model, 1, "warp")
    sim.forward(np.arange(1))
    sim.rollout(1, np.arange(1))
    return device


@pytest.fixture(scope="module")
def falls() -> dict[str, np.ndarray]:
    """N C MuJoCo falls: the state just before each one's largest contact force, and a state 0.1 s
    earlier (the impact ahead), with the arm targets held."""
    fm = load_fall_model(PhysicsSpec())
    m, ids = fm.model, np.arange(N)
    rng = np.random.default_rng(0)
    states = [tilt_state(fm, rng, FallInit()) for _ in range(N)]
    qpos, qvel = np.array([s[0] for s in states]), np.array([s[1] for s in states])
    ctrl = np.zeros((N, m.nu))
    ctrl[:, fm.arm_actuator_ids] = qpos[:, fm.arm_qpos_adr]
    cpu = make_simulator(m, N, "mujoco", nthread=1)
    start(cpu, qpos, qvel, ctrl)
    rec = cpu.rollout(800, ids, record=("qpos", "qvel", "sensordata"))
    force = rec["sensordata"][:, :, fm.force_slice].reshape(N, 800, fm.nbody, 3)
    peak = np.linalg.norm(force, axis=3).max(axis=2).argmax(axis=1)
    assert (peak > 60).all(), "every fall lands inside the recorded 2 s"
    rows = np.arange(N)
    return {
        "qpos": rec["qpos"][rows, peak - 1],
        "qvel": rec["qvel"][rows, peak - 1],
        "before_qpos": rec["qpos"][rows, peak - 41],
        "before_qvel": rec["qvel"][rows, peak - 41],
        "ctrl": ctrl,
    }


def _warp_at(m: mujoco.MjModel, qpos, qvel, ctrl):
    sim = make_simulator(m, len(qpos), "warp")
    return sim, start(sim, qpos, qvel, ctrl)


def test_from_the_same_states_the_sensors_and_contacts_agree(warp_engine, falls):
    fm = load_fall_model(PhysicsSpec())
    ref, ncon = c_forward(fm.model, falls["qpos"], falls["qvel"], falls["ctrl"])
    sim, ids = _warp_at(fm.model, falls["qpos"], falls["qvel"], falls["ctrl"])
    got = host(sim.get("sensordata", ids))
    force = np.abs(ref[:, fm.force_slice]).max()
    assert force > 1000, "the states are impacts"
    assert np.abs(got[:, fm.force_slice] - ref[:, fm.force_slice]).max() <= PEAK_REL * force
    acc = np.abs(ref[:, fm.acc_slice]).max()
    assert np.abs(got[:, fm.acc_slice] - ref[:, fm.acc_slice]).max() <= 1e-5 * acc
    trunk = slice(fm.trunk_pos_slice.start, fm.trunk_vel_slice.stop)
    assert np.abs(got[:, trunk] - ref[:, trunk]).max() <= 1e-5
    assert sim.contacts_per_world().tolist() == ncon.tolist()


def test_a_short_fall_through_the_impact_stays_within_tolerance(warp_engine, falls):
    fm = load_fall_model(PhysicsSpec())
    m = fm.model
    args = (falls["before_qpos"], falls["before_qvel"], falls["ctrl"])
    cpu = make_simulator(m, N, "mujoco", nthread=1)
    ids = start(cpu, *args)
    gpu, _ = _warp_at(m, *args)
    ref = cpu.rollout(48, ids, record=RECORD + ("qpos",))
    got = {f: host(a) for f, a in gpu.rollout(48, ids, record=RECORD + ("qpos",)).items()}
    assert np.abs(got["qpos"] - ref["qpos"]).max() < 1e-4
    peak = np.abs(ref["sensordata"][:, :, fm.force_slice]).max()
    assert peak > 1000, "the impact falls inside the rollout"
    assert np.abs(got["sensordata"][:, :, fm.force_slice] - ref["sensordata"][:, :, fm.force_slice]).max() < 1e-3 * peak
    assert np.abs(got["actuator_force"] - ref["actuator_force"]).max() < 1e-3 * np.abs(ref["actuator_force"]).max()


def test_a_subset_rollout_leaves_the_other_worlds_as_they_were(warp_engine, falls):
    fm = load_fall_model(PhysicsSpec())
    sim, ids = _warp_at(fm.model, falls["before_qpos"], falls["before_qvel"], falls["ctrl"])
    before = {f: host(sim.get(f, ids)) for f in ("qpos", "qvel", "ctrl")}
    control = np.repeat(falls["ctrl"][[1, 3], None], 4, axis=1) + 0.1
    rec = sim.rollout(4, np.array([1, 3]), control=control)
    assert rec["sensordata"].shape == (2, 4, fm.model.nsensordata)
    for f, values in before.items():
        after = host(sim.get(f, ids))
        assert np.array_equal(after[[0, 2, 4, 5, 6, 7]], values[[0, 2, 4, 5, 6, 7]])
    assert not np.array_equal(host(sim.get("qpos", ids))[[1, 3]], before["qpos"][[1, 3]])
    assert np.allclose(host(sim.get("ctrl", ids))[[1, 3]], falls["ctrl"][[1, 3]] + 0.1, atol=1e-6)


def test_the_fall_task_on_warp_gives_the_observations_rewards_and_damage_of_the_cpu_task(warp_engine, falls):
    """The same code (observation, damage folding, rewards) over either engine's records; on warp
    every array of a step is a tensor on the engine's device (nothing is copied to the host)."""
    spec = spec_from_dict("policy", {"sim": {"sim_hz": 50.0, "control_hz": 50.0}})
    warp_spec = dataclasses.replace(spec, sim=dataclasses.replace(spec.sim, engine="warp"))
    states = [(q, v, "along") for q, v in zip(falls["before_qpos"], falls["before_qvel"])]
    tasks = [FallTask(s, N, nthread=1) for s in (spec, warp_spec)]
    actions = np.random.default_rng(1).uniform(-1, 1, (6, N, 14))
    out = []
    for task in tasks:
        task.reset(states=states)
        steps = [task.step(a) for a in actions]
        out.append((task.observe(), steps, task.acc))
    (obs_c, steps_c, acc_c), (obs_w, steps_w, acc_w) = out
    device = tasks[1].sim.device
    for w in steps_w:
        arrays = [w.obs, w.reward, w.done, w.time_out, w.flagged, *w.terms.values()]
        assert all(isinstance(a, torch.Tensor) and a.device == device for a in arrays)
    assert all(isinstance(a, torch.Tensor) for a in (acc_w.max_fz, acc_w.top_sc, tasks[1].target))
    assert isinstance(obs_c, np.ndarray) and isinstance(steps_c[0].reward, np.ndarray)
    obs_w, acc_w = host(obs_w), acc_w.on_host()
    assert np.abs(obs_w - obs_c).max() < 1e-3
    for c, w in zip(steps_c, steps_w):
        assert np.array_equal(c.done, host(w.done)) and not host(w.flagged).any()
        for name in c.terms:
            assert np.allclose(host(w.terms[name]), c.terms[name], rtol=1e-3, atol=1e-9), name
        assert np.allclose(host(w.reward), c.reward, rtol=1e-3, atol=1e-9)
    assert acc_c.max_fz.max() > 1000, "the impact is inside the steps"
    assert np.allclose(acc_w.max_fz, acc_c.max_fz, rtol=1e-3)
    assert np.allclose(acc_w.max_sc, acc_c.max_sc, rtol=2e-3)
    assert np.array_equal(acc_w.max_fz_body, acc_c.max_fz_body)


def test_free_falls_run_on_warp_with_the_same_accounting(warp_engine, falls):
    fm = load_fall_model(PhysicsSpec())
    ground = PolicySpec().ground
    args = (falls["before_qpos"][:4], falls["before_qvel"][:4], falls["ctrl"][:4], 60, ground)
    ref = free_falls(fm, *args, nthread=1)
    got = free_falls(fm, *args, engine="warp")
    assert [o.steps for o in got.outcomes] == [o.steps for o in ref.outcomes]
    assert np.allclose(got.acc.max_fz, ref.acc.max_fz, rtol=1e-3)
    assert np.array_equal(got.acc.impact_step, ref.acc.impact_step)


def test_an_overflow_stops_the_run_with_the_sizes_it_needed(warp_engine, falls, monkeypatch):
    monkeypatch.setenv("BALLBOT_LAB_WARP_NCONMAX", "1")
    monkeypatch.setenv("BALLBOT_LAB_WARP_NJMAX", "4")
    fm = load_fall_model(PhysicsSpec())
    sim, ids = _warp_at(fm.model, falls["qpos"], falls["qvel"], falls["ctrl"])
    with pytest.raises(EngineOverflow, match=r"ran out of room .*contacts over 8 worlds \(room for 1 per world\)"):
        sim.rollout(1, ids)


def test_the_training_env_on_warp_keeps_the_records_on_the_device(warp_engine, monkeypatch):
    """rsl-rl's env over the warp fall task: observations, rewards and dones come as tensors on the
    engine's device, robots are restarted after their episode, and what reaches the host during the
    steps is never more than one value per robot (ids, flags; never the records)."""
    spec = spec_from_dict("policy", {"sim": {"sim_hz": 50.0, "control_hz": 50.0, "episode_s": 0.1, "engine": "warp"}})
    env = FallVecEnv(FallTask(spec, 4, nthread=1))
    device = env.task.sim.device
    sizes: list[int] = []

    def spy(x):
        sizes.append(int(x.numel()) if isinstance(x, torch.Tensor) else int(np.size(x)))
        return host(x)

    monkeypatch.setattr(fall_task, "host", spy)
    ended = 0
    for _ in range(8):
        obs, rewards, dones, extras = env.step(torch.rand(4, 14, device=device) * 2 - 1)
        assert obs["policy"].device == rewards.device == dones.device == device
        assert obs["policy"].shape == (4, 52) and torch.isfinite(obs["policy"]).all()
        ended += int(dones.sum())
    assert ended >= 4, "every robot timed out (0.1 s) and was restarted"
    assert isinstance(env.task.acc.max_sc, torch.Tensor) and (env.task.control_steps < 8).all()
    assert sizes and max(sizes) <= 4


@pytest.mark.parametrize("method", ["cluster_obs", "curriculum"])
def test_the_chapter_4_task_runs_on_warp_with_its_arrays_on_the_device(warp_engine, method):
    labels = {p: p % 3 for p in range(N_POSES)}
    sim = {"sim_hz": 50.0, "control_hz": 50.0, "episode_s": 0.1, "engine": "warp"}
    spec = spec_from_dict("ch4_policy", {"method": method, "sim": sim})
    task = Ch4FallTask(spec, 4, labels=labels, k=3, nthread=1, seed=0)
    task.reset()
    obs = task.observe()
    assert isinstance(obs, torch.Tensor) and obs.shape == (4, task.obs_dim)
    if method == "cluster_obs":
        clusters = [labels[int(p)] for p in np.atleast_1d(pose_of(host(obs)[:, :14], spec.grid))]
        np.testing.assert_array_equal(host(obs[:, OBS_DIM:]).argmax(axis=1), clusters)
    finished = 0
    for _ in range(6):
        result = task.step(torch.zeros(4, 14))
        assert result.obs.shape == (4, task.obs_dim) and isinstance(result.reward, torch.Tensor)
        done = torch.nonzero(result.done)[:, 0]
        finished += len(done)
        task.reset(done)
    assert finished >= 4, "the 0.1 s episodes ended and restarted"
    if method == "curriculum":
        assert task.curriculum is not None and task.curriculum.stages[0].episodes == finished
