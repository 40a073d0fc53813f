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
