"""Specs and sweep files: expansion, run ids, and the errors a user gets for bad input."""

from __future__ import annotations

from pathlib import Path

import pytest

from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec, canonical_json, run_id
from ballbot_lab.experiments import spec_from_dict, spec_from_json
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.sweep import load_sweep

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_grid_times_cases_times_seeds(tmp_path):
    path = write(
        tmp_path,
        """
kind = "freefall"
seeds = [0, 1, 2]
[base]
episodes = 4
[grid]
arms = ["along", "both_bent"]
physics.contact_timeconst = [0.02, 0.03]
[[cases]]
init = { tilt_max_deg = 4.0 }
[[cases]]
init = { tilt_max_deg = 6.0 }
""",
    )
    sweep = load_sweep(path)
    assert len(sweep.runs) == 2 * 2 * 2 * 3
    specs = [r.spec for r in sweep.runs]
    assert {s.arms for s in specs} == {"along", "both_bent"}
    assert {s.physics.contact_timeconst for s in specs} == {0.02, 0.03}
    assert {s.init.tilt_max_deg for s in specs} == {4.0, 6.0}
    assert {s.seed for s in specs} == {0, 1, 2}
    assert all(s.episodes == 4 for s in specs)
    assert len({r.id for r in sweep.runs}) == len(sweep.runs)
    assert [r.position for r in sweep.runs] == list(range(len(sweep.runs)))


def test_seed_count_and_cases_only(tmp_path):
    sweep = load_sweep(
        write(
            tmp_path,
            """
seeds = 2
[[cases]]
arms = "along"
[[cases]]
arms = "left_bent"
episodes = 3
""",
        )
    )
    assert [(r.spec.arms, r.spec.seed, r.spec.episodes) for r in sweep.runs] == [
        ("along", 0, 10),
        ("along", 1, 10),
        ("left_bent", 0, 3),
        ("left_bent", 1, 3),
    ]


def test_run_id_ignores_key_order_and_int_vs_float():
    a = spec_from_dict("freefall", {"arms": "along", "sim": {"sim_hz": 200, "control_hz": 25.0}, "seed": 3})
    b = spec_from_dict("freefall", {"seed": 3, "sim": {"control_hz": 25, "sim_hz": 200.0}, "arms": "along"})
    assert run_id(a) == run_id(b)
    assert run_id(a) != run_id(spec_from_dict("freefall", {"arms": "along", "seed": 4}))
    assert spec_from_json(canonical_json(a)) == a


def test_sweep_key_order_does_not_change_ids(tmp_path):
    one = load_sweep(write(tmp_path, "[grid]\narms = ['along']\n[base]\nepisodes = 2\nseed = 1\n"))
    two = load_sweep(write(tmp_path, "[base]\nseed = 1\nepisodes = 2\n[grid]\narms = ['along']\n"))
    assert [r.id for r in one.runs] == [r.id for r in two.runs]


def test_shipped_freefall_sweep_expands():
    sweep = load_sweep(REPO / "sweeps" / "freefall.toml")
    assert len(sweep.runs) == 4 * 3
    assert {r.spec.episodes for r in sweep.runs} == {100}
    assert {r.spec.arms for r in sweep.runs} == {"along", "left_bent", "right_bent", "both_bent"}


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[grid]\narm = ['along']\n", "unknown key grid.arm (did you mean 'arms'?)"),
        ("[base]\nepisodes = 0\n", "episodes must be at least 1"),
        ("[base]\nepisodes = 'ten'\n", "episodes must be an integer, got a string"),
        ("[base]\nsim = { sim_hz = 200.0, control_hz = 30.0 }\n", "does not divide"),
        ("[base]\narms = 'alongside'\n", "did you mean 'along'"),
        ("sedes = 3\n", "unknown key 'sedes' (did you mean 'seeds'?)"),
        ("[grid]\narms = []\n", "non-empty list"),
        ("[base]\ncount_ball = 1\n", "must be true or false"),
        ("[base\n", "not valid TOML"),
        ("seeds = 2\n[base]\nseed = 1\n", "seed is set both"),
        ("[base]\ninit = { tilt_min_deg = 6.0, tilt_max_deg = 2.0 }\n", "tilt_min_deg <= tilt_max_deg"),
    ],
)
def test_bad_sweep_files_name_the_problem(tmp_path, text, needle):
    with pytest.raises(UserError) as err:
        load_sweep(write(tmp_path, text))
    assert needle in str(err.value)
    assert str(tmp_path / "s.toml") in str(err.value)


def test_error_names_the_line(tmp_path):
    with pytest.raises(UserError, match=r"line 3"):
        load_sweep(write(tmp_path, "seeds = 1\n[grid]\narm = ['along']\n"))


def test_missing_sweep_file(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_sweep(tmp_path / "nope.toml")


def test_sim_spec_derived_values():
    sim = SimSpec(sim_hz=200.0, control_hz=12.5, episode_s=5.0)
    assert sim.decimation == 16 and sim.max_steps == 1000 and sim.timestep == 0.005
    assert FreeFallSpec().sim.decimation == 1


def test_a_large_sweep_needs_allow_large_and_reports_its_progress(tmp_path, monkeypatch):
    import ballbot_lab.sweep as sweep_module

    monkeypatch.setattr(sweep_module, "MAX_RUNS", 5)
    path = write(tmp_path, "seeds = 3\n[grid]\narms = ['along', 'left_bent']\n")
    with pytest.raises(UserError, match="expands to 6 runs, above the limit of 5 runs; pass --allow-large"):
        load_sweep(path)
    seen: list[tuple[int, int]] = []
    sweep = load_sweep(path, allow_large=True, on_progress=lambda done, total: seen.append((done, total)))
    assert len(sweep.runs) == 6 and seen[-1] == (6, 6)


def test_equal_cases_are_refused_and_runs_resolving_to_one_spec_are_noted(tmp_path):
    with pytest.raises(UserError, match=r"cases\[1\] repeats cases\[0\]"):
        load_sweep(write(tmp_path, "[[cases]]\narms = 'along'\n[[cases]]\narms = 'along'\n"))
    # a free fall moves no target: its nominal rates change nothing, so both grid values are one run
    merged = load_sweep(write(tmp_path, "[grid]\nsim.sim_hz = [50.0, 100.0]\n"))
    assert len(merged.runs) == 1 and "1 of the 2 combinations" in merged.notes[0]
    # the scripted reflex learns nothing: a sweep's seeds give one reflex run beside each seed's policy
    text = 'kind = "policy"\nseeds = [0, 1, 2]\n[[cases]]\ncontroller = "reflex"\n[[cases]]\ncontroller = "ppo"\n'
    both = load_sweep(write(tmp_path, text))
    runs = sorted((r.spec.controller, r.spec.seed) for r in both.runs)
    assert runs == [("ppo", 0), ("ppo", 1), ("ppo", 2), ("reflex", 0)]
    assert "2 of the 6 combinations" in both.notes[0]


@pytest.mark.parametrize(
    "text, needle",
    [
        ("", "no runs defined"),
        ('name = "x"\nkind = "freefall"\n', "no runs defined"),
        (f'name = "{"n" * 101}"\nseeds = 1\n', "name is 101 characters long, above the limit of 100"),
        ("[base]\nsim = 50\n", "base.sim must be a table of settings (sim_hz, control_hz, episode_s, ...)"),
        ("[base]\nepisodes = 100001\n", "episodes = 100001 is above the limit of 100000 falls per run"),
        ("[base]\nsim = { sim_hz = 50, control_hz = 5e-324 }\n", "control_hz must be in [1, 20000] Hz"),
        ("[base]\nsim = { episode_s = 0.01 }\n", "shorter than one control step"),
    ],
)
def test_sweeps_that_cannot_run_are_refused(tmp_path, text, needle):
    with pytest.raises(UserError) as err:
        load_sweep(write(tmp_path, text))
    assert needle in str(err.value)


def test_binary_and_directory_sweep_files_are_named(tmp_path):
    (tmp_path / "b.toml").write_bytes(b"seeds = 1\n\xff\xfe")
    with pytest.raises(UserError, match=r"is not a UTF-8 text file \(byte 0xff at offset 10\)"):
        load_sweep(tmp_path / "b.toml")
    with pytest.raises(UserError, match="is a directory"):
        load_sweep(tmp_path)


def test_limits_count_the_physics_steps_and_the_memory_of_a_run():
    from ballbot_lab.core.spec import MAX_SIM_STEPS, check_memory

    with pytest.raises(UserError, match=r"physics steps, above the limit of 1e\+12"):
        spec_from_dict("policy", {"ppo": {"total_steps": MAX_SIM_STEPS}})
    thesis = spec_from_dict("policy", {})  # Table 3.1: 8192 robots x 32 steps
    need, what = thesis.memory_bytes()
    assert 1 << 30 < need < 4 << 30 and "8192 training robots" in what
    check_memory(thesis, "spec", available=64 << 30)
    with pytest.raises(UserError, match=r"need about .* GiB of memory, more than 90% of the 1 GiB this machine"):
        check_memory(thesis, "spec", available=1 << 30)
