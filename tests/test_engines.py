"""Choosing the engine: the spec field, its run ids, the flags, and what is refused (no Warp needed)."""

from __future__ import annotations

import dataclasses
import importlib.util

import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.spec import SimSpec, canonical_json, run_id
from ballbot_lab.engines import base
from ballbot_lab.experiments import spec_from_dict, stored_spec
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.sweep import load_spec_file, load_sweep


def test_the_engine_is_part_of_the_run_id_and_old_runs_keep_theirs():
    spec = PolicySpec()
    warp = dataclasses.replace(spec, sim=dataclasses.replace(spec.sim, engine="warp"))
    assert '"engine"' not in canonical_json(spec) and '"engine":"warp"' in canonical_json(warp)
    assert run_id(warp) != run_id(spec)
    stored = dataclasses.asdict(spec)
    del stored["sim"]["engine"], stored["observation"]
    assert stored_spec("policy", stored).sim.engine == "mujoco"
    assert run_id(stored_spec("policy", stored)) == run_id(spec)


def test_unknown_engines_and_the_chapter_5_models_on_warp_are_refused():
    with pytest.raises(UserError, match=r"sim.engine = 'wrap': choose 'mujoco' or 'warp' \(did you mean 'warp'\?\)"):
        spec_from_dict("policy", {"sim": {"engine": "wrap"}})
    with pytest.raises(UserError, match="anisotropic-capsule wheels are a C collision function"):
        spec_from_dict("balance", {"paradigm": "aniso_capsules", "sim": {"engine": "warp"}})
    with pytest.raises(UserError, match="chapter 5 models step on C MuJoCo's batch only"):
        spec_from_dict("balance", {"paradigm": "ideal_omni", "sim": {"engine": "warp"}})
    assert SimSpec(engine="warp").engine == "warp"


def test_engine_flags_set_every_run_and_a_missing_extra_is_refused_before_anything_is_stored(tmp_path, monkeypatch):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        'name = "s"\nkind = "policy"\n[base]\nppo = { total_steps = 10 }\n'
        '[[cases]]\nsim = { engine = "mujoco" }\n[[cases]]\narms = "left_bent"\n'
    )
    plan = load_sweep(sweep, engine="warp")
    assert [r.spec.sim.engine for r in plan.runs] == ["warp", "warp"]
    spec = tmp_path / "p.toml"
    spec.write_text('kind = "policy"\nsim = { engine = "warp" }\n')
    assert load_spec_file(spec, "policy", engine="mujoco").sim.engine == "mujoco"

    real = importlib.util.find_spec
    monkeypatch.setattr(base.importlib.util, "find_spec", lambda name: None if "warp" in name else real(name))
    monkeypatch.chdir(tmp_path)
    for args in (["train", str(spec)], ["sweep", str(sweep), "--engine", "warp"]):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2 and "needs MuJoCo Warp, which is not installed" in result.output
    assert not (tmp_path / "results.sqlite").exists() and not (tmp_path / "runs").exists()
    for flag, value, said in (("--engine", "wrap", "choose mujoco or warp"), ("--device", "gpu", "choose cpu, cuda")):
        result = CliRunner().invoke(app, ["train", str(spec), flag, value])
        assert result.exit_code == 2 and said in result.output
