"""The package itself: what `import ballbot_lab` does and does not do, and names pytest would take."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import ballbot_lab

PACKAGE = Path(ballbot_lab.__file__).parent


def run_python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120).stdout


def test_import_registers_the_envs_and_imports_no_simulator_or_learner():
    out = run_python(
        "import sys, ballbot_lab, gymnasium\n"
        "heavy = ('mujoco', 'torch', 'rsl_rl', 'ballbot_lab.falls.gym_env', 'ballbot_lab.balance.gym_env')\n"
        "print([m for m in heavy if m in sys.modules])\n"
        "print(sorted(e for e in gymnasium.registry if e.startswith('Ballbot')))\n"
    )
    loaded, registered = out.splitlines()
    assert loaded == "[]"
    assert registered == str(sorted(env_id for env_id, _ in ballbot_lab.GYM_ENVS))


def test_make_builds_each_env_after_only_the_package_import():
    out = run_python(
        "import sys, gymnasium, ballbot_lab\n"
        "for env_id, _ in ballbot_lab.GYM_ENVS:\n"
        "    env = type(gymnasium.make(env_id).unwrapped)\n"
        "    print(env_id, f'{env.__module__}:{env.__name__}', sys.modules[env.__module__].ENV_ID)\n"
    )
    # each id builds its class, whose module names the same id
    assert out.splitlines() == [f"{env_id} {entry_point} {env_id}" for env_id, entry_point in ballbot_lab.GYM_ENVS]


def test_no_library_function_is_named_like_a_test():
    # pytest collects a module-level test_* function wherever a test module imports it
    found = [
        f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for node in ast.parse(path.read_text()).body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test")
    ]
    assert found == []
