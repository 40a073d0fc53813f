"""Bad input, table-driven: every command refuses each case with one `error: ...` line and exit code
2 before any work, with no traceback, the database byte-identical and no file added or changed in
the folder it runs in (issue 13).

Each `Case` is an argv (run in-process through Typer's CliRunner against the app, in a fresh folder
that holds `results.sqlite` in the state `db` names), the files it needs, and a phrase of the
message. The databases are copies of one template built once per module: a sweep `tiny` with one
done free fall, a done chapter 5 (planar, PPO) run with a TorchScript policy, and a failed clone of
the free fall whose id shares its first characters (an ambiguous prefix).
"""

from __future__ import annotations

import gc
import hashlib
import os
import shutil
import sqlite3
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ballbot_lab.cli.main import app

STRAY_WAL = (
    "a garbage -wal file beside the database: SQLite treats a WAL with a bad header as empty and resets it on "
    "open, so the command works (nothing stored is lost) but the folder changes; not detected yet"
)
"""Cases another branch (store/ and cli/common.open_db: database integrity) fixes."""
DIR = object()
"""A `files` value: make a directory of that name."""
READ_ONLY_DIR = object()
"""A `files` value: make a directory of that name that nobody but root may write."""


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    phrase: str
    files: dict[str, object] = field(default_factory=dict)
    db: str = "none"
    """none (no database), done (the template), or a damaged copy (see DB_STATES)."""
    xfail: str | None = None
    as_root_ok: bool = False
    """Root may write where the case expects a refusal (a read-only folder): skipped as root."""


def case(id: str, argv: str | list[str], phrase: str, **kw: object) -> Case:
    return Case(id, tuple(argv.split() if isinstance(argv, str) else argv), phrase, **kw)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- files the cases read
FREEFALL = 'kind = "freefall"\n'
POLICY = 'kind = "policy"\n'
BALANCE = 'kind = "balance"\n'
CH4 = 'kind = "ch4_policy"\n'
CHEAP_POLICY = 'kind = "policy"\ncontroller = "reflex"\neval = { episodes = 1 }\n'
"""A valid spec that would run in seconds: the cases with a bad flag or database beside it."""
TWO_RUNS = 'name = "two"\nkind = "freefall"\nseeds = [5, 6]\n[base]\nepisodes = 1\n'
BINARY = bytes(range(256)) * 8
LONG_NAME = "n" * 100_000


def sweep_case(id: str, text: str | bytes, phrase: str, *flags: str, db: str = "none", **kw: object) -> Case:
    return case(id, ["sweep", "s.toml", *flags], phrase, files={"s.toml": text}, db=db, **kw)


def spec_case(id: str, text: str | bytes, phrase: str, *flags: str, db: str = "none", **kw: object) -> Case:
    return case(id, ["train", "spec.toml", *flags], phrase, files={"spec.toml": text}, db=db, **kw)


CASES: list[Case] = [
    # ------------------------------------------------------------------ top level
    case("unknown-command", "swep s.toml", "no such command"),
    case("unknown-db-command", "db frob", "no such command"),
    # ------------------------------------------------------------------ sweep: the file
    case("sweep-missing-file", "sweep missing.toml", "does not exist"),
    case("sweep-directory", "sweep folder", "is a directory", files={"folder": DIR}),
    case("sweep-no-argument", "sweep", "missing argument"),
    sweep_case("sweep-binary", BINARY, "not a UTF-8 text file"),
    sweep_case("sweep-empty", "", "no runs defined"),
    sweep_case("sweep-not-toml", "[grid\narms = 1\n", "not valid TOML"),
    sweep_case("sweep-unknown-top-key", FREEFALL + "sedes = 3\n", "unknown key 'sedes'"),
    sweep_case("sweep-unknown-kind", 'kind = "freefal"\n', "not a kind a sweep runs"),
    sweep_case("sweep-name-huge", FREEFALL + f'name = "{LONG_NAME}"\n', "name is 100000 characters"),
    sweep_case("sweep-seeds-zero", FREEFALL + "seeds = 0\n", "need at least one seed"),
    sweep_case("sweep-seeds-repeat", FREEFALL + "seeds = [1, 1]\n", "repeats a seed"),
    sweep_case("sweep-seeds-huge-count", FREEFALL + "seeds = 10000000\n", "above the limit of 100000 runs"),
    sweep_case("sweep-grid-unknown-key", FREEFALL + "[grid]\narmz = ['along']\n", "did you mean 'arms'"),
    sweep_case(
        "sweep-grid-million",
        FREEFALL + "seeds = 1000\n[grid]\nepisodes = [" + ", ".join(map(str, range(1, 1001))) + "]\n",
        "above the limit of 100000 runs",
        "--dry-run",
    ),
    sweep_case(
        "sweep-cases-identical",
        FREEFALL + '[[cases]]\narms = "along"\n[[cases]]\narms = "along"\n',
        "cases[1] repeats cases[0]",
    ),
    sweep_case(
        "sweep-cases-bad-second",
        FREEFALL + '[[cases]]\narms = "along"\n[[cases]]\nepisodes = 0\n',
        "episodes must be at least 1",
    ),
    # ------------------------------------------------------------------ sweep: spec values
    sweep_case("sweep-sim-number", FREEFALL + "[base]\nsim = 50\n", "base.sim must be a table"),
    sweep_case("sweep-episodes-huge", FREEFALL + "[base]\nepisodes = 1000000000000\n", "above the limit"),
    sweep_case(
        "sweep-rates-extreme", FREEFALL + "[base]\nsim = {sim_hz = 1e300, control_hz = 1e-300}\n", "sim_hz must be in"
    ),
    sweep_case(
        "sweep-control-denormal",
        POLICY + "[base]\nsim = {sim_hz = 50, control_hz = 5e-324}\n",
        "control_hz must be in",
    ),
    sweep_case(
        "sweep-sim-denormal", FREEFALL + "[base]\nsim = {sim_hz = 5e-324, control_hz = 5e-324}\n", "sim_hz must be in"
    ),
    sweep_case("sweep-episode-s-huge", FREEFALL + "[base]\nsim.episode_s = 1e308\n", "episode_s must be in"),
    sweep_case("sweep-episode-s-nan", FREEFALL + "[base]\nsim.episode_s = nan\n", "must be finite"),
    sweep_case(
        "sweep-trace-memory",
        FREEFALL + "[base]\nphysics = { hz = 20000 }\nsim = { episode_s = 3600 }\n",
        "of memory",
    ),
    sweep_case("sweep-num-envs-huge", POLICY + "[base]\nppo.num_envs = 1000000000\n", "num_envs = 1000000000 is above"),
    sweep_case("sweep-hidden-huge", POLICY + "[base]\nppo.hidden = [1000000000]\n", "hidden"),
    sweep_case("sweep-total-steps-huge", POLICY + "[base]\nppo.total_steps = 9000000000000000000\n", "above the limit"),
    sweep_case("sweep-learning-rate-negative", POLICY + "[base]\nppo.learning_rate = -1\n", "learning_rate"),
    sweep_case("sweep-epochs-huge", POLICY + "[base]\nppo.epochs = 1000000000\n", "epochs"),
    sweep_case("sweep-eval-episodes-huge", POLICY + "[base]\neval.episodes = 1000000000000\n", "above the limit"),
    sweep_case("sweep-balance-num-envs", BALANCE + "[base]\nppo.num_envs = 1000000000\n", "is above"),
    sweep_case("sweep-balance-duration", BALANCE + "[base]\neval.duration_s = 1e308\n", "duration_s"),
    sweep_case("sweep-balance-eval-episodes", BALANCE + "[base]\neval.episodes = 1000000000\n", "above the limit"),
    sweep_case("sweep-ch4-eval-huge", CH4 + "[base]\neval_episodes = 1000000000000\n", "above the limit"),
    sweep_case("sweep-ch4-observation-frame", CH4 + "[base]\nobservation = { frame = 1 }\n", "observation.frame"),
    # ------------------------------------------------------------------ sweep: flags
    sweep_case("sweep-jobs-zero", TWO_RUNS, "--jobs", "--jobs", "0"),
    sweep_case("sweep-jobs-text", TWO_RUNS, "--jobs", "--jobs", "abc"),
    sweep_case("sweep-slurm-time-zero", TWO_RUNS, "--slurm-time", "--slurm-time", "0"),
    sweep_case("sweep-slurm-time-nan", TWO_RUNS, "--slurm-time", "--slurm-time", "nan"),
    sweep_case("sweep-stale-nan", TWO_RUNS, "--stale-after", "--stale-after", "nan"),
    sweep_case("sweep-retry-stale-inf", TWO_RUNS, "--stale-after", "--retry-stale", "--stale-after", "inf", db="done"),
    sweep_case(
        "sweep-retry-stale-huge", TWO_RUNS, "--stale-after", "--retry-stale", "--stale-after", "1e15", db="done"
    ),
    sweep_case("sweep-unknown-flag", TWO_RUNS, "no such option", "--fast"),
    sweep_case("sweep-run-root-proc", TWO_RUNS, "--run-root", "--run-root", "/proc/runs"),
    case(
        "sweep-run-root-file",
        "sweep s.toml --run-root notes.txt",
        "--run-root",
        files={"s.toml": TWO_RUNS, "notes.txt": "notes\n"},
    ),
    # ------------------------------------------------------------------ sweep: databases
    sweep_case("sweep-db-garbage", TWO_RUNS, "not a SQLite file", db="garbage"),
    sweep_case("sweep-db-dir", TWO_RUNS, "is a directory", db="dir"),
    sweep_case("sweep-db-newer", TWO_RUNS, "99", db="newer"),
    sweep_case("sweep-db-nodriver", TWO_RUNS, "mysql+nodriver", "--db", "mysql+nodriver://x/y"),
    sweep_case("sweep-db-proc", TWO_RUNS, "/proc", "--db", "sqlite:////proc/nope/results.sqlite"),
    sweep_case("sweep-db-truncated", TWO_RUNS, "results.sqlite", db="truncated"),
    sweep_case("sweep-db-stray-wal", TWO_RUNS, "results.sqlite", db="wal", xfail=STRAY_WAL),
    # ------------------------------------------------------------------ train: spec files
    case("train-missing-file", "train missing.toml", "does not exist"),
    case("train-directory", "train folder", "is a directory", files={"folder": DIR}),
    spec_case("train-binary", BINARY, "not a UTF-8 text file"),
    spec_case("train-empty", "", "no settings"),
    spec_case("train-engine-unknown", POLICY + 'sim = { engine = "wrap" }\n', "did you mean 'warp'"),
    spec_case("train-engine-flag-unknown", CHEAP_POLICY, "choose mujoco or warp", "--engine", "wrap"),
    spec_case("train-device-flag-unknown", CHEAP_POLICY, "choose cpu, cuda or cuda:n", "--device", "gpu"),
    spec_case(
        "train-balance-capsules-on-warp",
        BALANCE + 'paradigm = "aniso_capsules"\nsim = { engine = "warp" }\n',
        "mujoco warp never calls",
    ),
    sweep_case("sweep-engine-flag-unknown", TWO_RUNS, "choose mujoco or warp", "--engine", "wrap"),
    sweep_case("sweep-engine-flag-balance", BALANCE, "the anisotropic-capsule wheels", "--engine", "warp"),
    spec_case("train-observation-frame", POLICY + 'observation = { frame = "trunk" }\n', "choose one of world, base"),
    spec_case("train-kind-freefall", FREEFALL, "this command runs"),
    spec_case("train-num-envs-huge", POLICY + "ppo = { num_envs = 1000000000 }\n", "is above"),
    spec_case("train-control-denormal", POLICY + "sim = { sim_hz = 200, control_hz = 5e-324 }\n", "control_hz"),
    spec_case("train-total-steps-huge", POLICY + "ppo = { total_steps = 9000000000000000000 }\n", "above the limit"),
    spec_case("train-balance-num-envs", BALANCE + "ppo = { num_envs = 1000000000 }\n", "is above"),
    spec_case("train-balance-sim-hz", BALANCE + "sim = { sim_hz = 1e9 }\n", "sim_hz must be in"),
    spec_case("train-balance-memory", BALANCE + "eval = { episodes = 100000, duration_s = 3600 }\n", "of memory"),
    spec_case("train-mixed-test-arms", POLICY + 'arms = "mixed"\neval = { test_arms = ["x"] }\n', "test_arms"),
    spec_case("train-run-root-proc", CHEAP_POLICY, "--run-root", "--run-root", "/proc/runs"),
    spec_case("train-db-garbage", CHEAP_POLICY, "not a SQLite file", db="garbage"),
    spec_case("train-db-newer", CHEAP_POLICY, "99", db="newer"),
    case("train-no-argument", "train", "missing argument"),
    # ------------------------------------------------------------------ freefall
    case("freefall-episodes-zero", "freefall --episodes 0", "episodes must be at least 1"),
    case("freefall-episodes-huge", "freefall --episodes 1000000000000", "above the limit"),
    case("freefall-episodes-text", "freefall --episodes abc", "--episodes"),
    case("freefall-arms-typo", "freefall --arms alng", "did you mean 'along'"),
    case("freefall-seed-negative", "freefall --seed -1", "seed must be >= 0"),
    case("freefall-hz-nan", "freefall --physics-hz nan", "must be finite"),
    case("freefall-hz-zero", "freefall --physics-hz 0", "physics.hz must be in"),
    case("freefall-hz-huge", "freefall --physics-hz 1e9", "physics.hz must be in"),
    case("freefall-format", "freefall --format pdf", "--format 'pdf'"),
    case("freefall-db-dir", "freefall --episodes 1", "is a directory", db="dir"),
    case("freefall-db-garbage", "freefall --episodes 1", "not a SQLite file", db="garbage"),
    case("freefall-db-newer", "freefall --episodes 1", "99", db="newer"),
    case("freefall-run-root-proc", "freefall --episodes 1 --run-root /proc/runs", "--run-root"),
    # ------------------------------------------------------------------ evaluate
    case("evaluate-unknown-run", "evaluate ffffffff", "no run with id starting 'ffffffff'", db="done"),
    case("evaluate-ambiguous", "evaluate {prefix}", "is ambiguous", db="done"),
    case("evaluate-empty-id", ["evaluate", ""], "empty run id", db="done"),
    case("evaluate-freefall-run", "evaluate {run}", "evaluate takes", db="done"),
    case("evaluate-episodes-zero", "evaluate {bal} --episodes 0", "--episodes", db="done"),
    case("evaluate-episodes-huge", "evaluate {bal} --episodes 1000000000000", "above the limit", db="done"),
    case("evaluate-test-arms-balance", "evaluate {bal} --test-arms along", "--test-arms is for policy runs", db="done"),
    case("evaluate-policy-garbage", "evaluate {bal}", "policy.pt", db="ckpt-garbage"),
    case("evaluate-policy-empty", "evaluate {bal}", "policy.pt", db="ckpt-empty"),
    case("evaluate-policy-text", "evaluate {bal}", "policy.pt", db="ckpt-text"),
    case("evaluate-policy-missing", "evaluate {bal}", "policy.pt", db="ckpt-missing"),
    case("evaluate-policy-directory", "evaluate {bal}", "policy.pt", db="ckpt-dir"),
    case("evaluate-policy-not-torchscript", "evaluate {bal}", "policy.pt", db="ckpt-state-dict"),
    case("evaluate-no-db", "evaluate abc", "does not exist"),
    case("evaluate-db-garbage", "evaluate abc", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ render
    case("render-not-mp4", "render {run} --out fall.avi", "give a .mp4 path", db="done"),
    case("render-out-proc", "render {run} --out /proc/fall.mp4", "--out /proc/fall.mp4", db="done"),
    case("render-out-sys", "render {run} --out /sys/fall.mp4", "--out /sys/fall.mp4", db="done"),
    case(
        "render-out-under-file",
        "render {run} --out notes.txt/fall.mp4",
        "not a directory",
        files={"notes.txt": "notes\n"},
        db="done",
    ),
    case("render-out-directory", "render {run} --out clip.mp4", "is a directory", files={"clip.mp4": DIR}, db="done"),
    case(
        "render-out-read-only",
        "render {run} --out locked/fall.mp4",
        "--out",
        files={"locked": READ_ONLY_DIR},
        db="done",
        as_root_ok=True,
    ),
    case("render-episode-missing", "render {run} --episode 7", "episode 7", db="done"),
    case("render-unknown-run", "render ffffffff", "no run with id", db="done"),
    case("render-ambiguous", "render {prefix}", "is ambiguous", db="done"),
    case("render-db-newer", "render abc", "99", db="newer"),
    # ------------------------------------------------------------------ report
    case("report-unknown-table", "report --table 3.55", "unknown table", db="done"),
    case("report-unknown-figure", "report --figure Z.9", "Z.9", db="done"),
    case("report-table-and-figure", "report --table 3.5 --figure A.1", "give one of --table or --figure", db="done"),
    case("report-neither", "report", "give one of --table or --figure", db="done"),
    case("report-format", "report --table 3.5 --format pdf", "--format 'pdf'", db="done"),
    case("report-figure-out-proc", "report --figure A.1 --out /proc/x", "--out /proc/x", db="done"),
    case(
        "report-figure-out-under-file",
        "report --figure A.1 --out notes.txt/x",
        "not a directory",
        files={"notes.txt": "notes\n"},
        db="done",
    ),
    case("report-db-garbage", "report --table 3.5", "not a SQLite file", db="garbage"),
    case("report-db-empty-file", "report --table 3.5", "results.sqlite", db="empty"),
    case("report-db-newer", "report --table 3.5", "99", db="newer"),
    # ------------------------------------------------------------------ cluster
    case("cluster-k-text", "cluster --k abc", "--k"),
    case("cluster-k-too-many", "cluster --k 625", "--k 625"),
    case("cluster-k-huge", "cluster --k 1000000000", "--k 1000000000"),
    case("cluster-k-and-scan", "cluster --k 4 --scan", "--k and --scan"),
    case("cluster-nothing", "cluster", "give --k K"),
    case("cluster-show-no-k", "cluster --show", "--show needs --k"),
    case("cluster-show-rebuild", "cluster --k 12 --show --rebuild", "drop --rebuild", db="done"),
    case("cluster-show-missing", "cluster --k 12 --show", "no clustering k12", db="done"),
    case("cluster-episodes-zero", "cluster --k 4 --episodes 0", "--episodes"),
    case("cluster-episodes-huge", "cluster --k 4 --episodes 1000000000", "above the limit"),
    case("cluster-poses-range", "cluster --k 4 --poses 0-700", "pose ids are 0..624"),
    case("cluster-db-garbage", "cluster --k 4 --poses 0-1 --episodes 1", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ calibrate
    case("calibrate-target", "calibrate --to paper", "--to 'paper'"),
    case("calibrate-fit", "calibrate --fit stiffness", "--fit 'stiffness'"),
    case("calibrate-trials-huge", "calibrate --trials 1000000000", "--trials"),
    case("calibrate-hz-nan", "calibrate --hz nan", "--hz"),
    case("calibrate-hz-huge", "calibrate --hz 1e9", "--hz"),
    case("calibrate-name-empty", ["calibrate", "--name", ""], "--name must be 1 to 100 characters"),
    case("calibrate-name-huge", ["calibrate", "--name", LONG_NAME], "--name must be 1 to 100 characters"),
    case("calibrate-out-proc", "calibrate --out /proc/x.toml", "--out /proc/x.toml"),
    case("calibrate-out-no-folder", "calibrate --out nowhere/x.toml", "does not exist"),
    case("calibrate-out-directory", "calibrate --out folder", "is a directory", files={"folder": DIR}),
    case("calibrate-db-garbage", "calibrate --trials 1 --falls 1 --no-write", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ physics convergence
    case("convergence-arms", "physics convergence --arms up", "--arms 'up'"),
    case("convergence-falls-zero", "physics convergence --falls 0", "--falls"),
    case("convergence-falls-huge", "physics convergence --falls 1000000000000", "above the limit"),
    case("convergence-rates-text", "physics convergence --rates abc", "--rates 'abc'"),
    case("convergence-rates-zero", "physics convergence --rates 0,100", "--rates"),
    case("convergence-rates-nan", "physics convergence --rates nan", "--rates"),
    case("convergence-jobs-zero", "physics convergence --jobs 0", "--jobs"),
    case("convergence-out-proc", "physics convergence --falls 1 --rates 100 --out /proc/x", "--out /proc/x"),
    case("convergence-db-garbage", "physics convergence --falls 1 --rates 100", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ runs
    case("runs-status", "runs --status bogus", "--status 'bogus'", db="done"),
    case("runs-kind", "runs --kind nokind", "--kind 'nokind'", db="done"),
    case("runs-kind-typo", "runs --kind freefal", "did you mean 'freefall'", db="done"),
    case("runs-no-db", "runs", "does not exist"),
    case("runs-db-garbage", "runs", "not a SQLite file", db="garbage"),
    case("runs-db-dir", "runs", "is a directory", db="dir"),
    case("runs-db-empty-file", "runs", "results.sqlite", db="empty"),
    case("runs-db-newer", "runs", "99", db="newer"),
    case("runs-db-truncated", "runs", "results.sqlite", db="truncated"),
    case("runs-db-stray-wal", "runs", "results.sqlite", db="wal", xfail=STRAY_WAL),
    # ------------------------------------------------------------------ show
    case("show-unknown", "show abcdef", "no run with id starting 'abcdef'", db="done"),
    case("show-ambiguous", "show {prefix}", "is ambiguous", db="done"),
    case("show-empty", ["show", ""], "empty run id", db="done"),
    case("show-no-db", "show abc", "does not exist"),
    case("show-db-garbage", "show abc", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ status
    case("status-stale-inf", "status --stale-after inf", "--stale-after", db="done"),
    case("status-stale-huge", "status --stale-after 1e15", "--stale-after", db="done"),
    case("status-stale-nan", "status --stale-after nan", "--stale-after", db="done"),
    case("status-stale-negative", "status --stale-after -1", "--stale-after", db="done"),
    case("status-stale-text", "status --stale-after soon", "--stale-after", db="done"),
    case("status-unknown-sweep", "status --sweep nosuch", "no sweep named 'nosuch'", db="done"),
    case("status-no-db", "status", "does not exist"),
    case("status-db-garbage", "status", "not a SQLite file", db="garbage"),
    # ------------------------------------------------------------------ db info / upgrade
    case("db-info-no-db", "db info", "does not exist"),
    case("db-info-dir", "db info", "is a directory", db="dir"),
    case("db-info-garbage", "db info", "not a SQLite file", db="garbage"),
    case("db-info-newer", "db info", "99", db="newer"),
    case("db-upgrade-dir", "db upgrade", "is a directory", db="dir"),
    case("db-upgrade-garbage", "db upgrade", "not a SQLite file", db="garbage"),
    case("db-upgrade-newer", "db upgrade", "99", db="newer"),
    case("db-upgrade-unknown-revision", "db upgrade", "9999", db="alembic"),
    case("db-upgrade-proc", "db upgrade --db sqlite:////proc/nope/x.sqlite", "/proc"),
    case("db-upgrade-truncated", "db upgrade", "results.sqlite", db="truncated"),
    # ------------------------------------------------------------------ bench
    case("bench-freefall-nsim-zero", "bench freefall --nsim 0", "--nsim"),
    case("bench-freefall-nsim-huge", "bench freefall --nsim 1000000000", "--nsim"),
    case("bench-freefall-hz-nan", "bench freefall --sim-hz nan", "--sim-hz"),
    case("bench-freefall-hz-inf", "bench freefall --sim-hz inf", "--sim-hz"),
    case("bench-train-envs-huge", "bench train --num-envs 1000000000", "--num-envs"),
    case("bench-train-control-hz", "bench train --control-hz 30", "--control-hz 30"),
    case("bench-train-control-hz-zero", "bench train --control-hz 0", "--control-hz"),
    case("bench-train-control-hz-nan", "bench train --control-hz nan", "--control-hz"),
    case("bench-executors-missing-sweep", "bench executors missing.toml", "does not exist"),
    case("bench-executors-unknown", "bench executors s.toml --executor nope", "nope", files={"s.toml": TWO_RUNS}),
    case("bench-executors-jobs-zero", "bench executors s.toml --jobs 0", "--jobs", files={"s.toml": TWO_RUNS}),
]


# --------------------------------------------------------------------------- databases
def _sql(path: Path, *statements: str) -> None:
    con = sqlite3.connect(path)
    try:
        for s in statements:
            con.execute(s)
        con.commit()
    finally:
        con.close()


def _checkpoint(tmp: Path, ids: dict[str, str]) -> Path:
    return tmp / "runs" / ids["bal"] / "train" / "checkpoints" / "policy.pt"


def _replace_with_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _state_dict(tmp: Path, ids: dict[str, str]) -> bytes:
    return (_checkpoint(tmp, ids).parent / "model_1.pt").read_bytes()


DB_STATES: dict[str, Callable[[Path, dict[str, str]], None]] = {
    "garbage": lambda tmp, ids: (tmp / "results.sqlite").write_bytes(b"\x00\x17garbage" * 500),
    "text": lambda tmp, ids: (tmp / "results.sqlite").write_text("my lab notes\n" * 100),
    "empty": lambda tmp, ids: (tmp / "results.sqlite").write_bytes(b""),
    "dir": lambda tmp, ids: (tmp / "results.sqlite").mkdir(),
    "foreign": lambda tmp, ids: _sql(
        tmp / "results.sqlite", "CREATE TABLE notes (x TEXT)", "INSERT INTO notes VALUES (1)"
    ),
    "newer": lambda tmp, ids: _sql(tmp / "results.sqlite", "UPDATE schema_info SET version = 99"),
    "alembic": lambda tmp, ids: _sql(tmp / "results.sqlite", "UPDATE alembic_version SET version_num = '9999'"),
    "truncated": lambda tmp, ids: os.truncate(tmp / "results.sqlite", 3000),
    "wal": lambda tmp, ids: (tmp / "results.sqlite-wal").write_bytes(b"\x37\x7f\x06\x82" + b"\x00garbage" * 100),
    "ckpt-garbage": lambda tmp, ids: _checkpoint(tmp, ids).write_bytes(b"\x00\x17garbage" * 500),
    "ckpt-empty": lambda tmp, ids: _checkpoint(tmp, ids).write_bytes(b""),
    "ckpt-text": lambda tmp, ids: _checkpoint(tmp, ids).write_text("a policy, I promise\n"),
    "ckpt-missing": lambda tmp, ids: _checkpoint(tmp, ids).unlink(),
    "ckpt-dir": lambda tmp, ids: _replace_with_folder(_checkpoint(tmp, ids)),
    "ckpt-state-dict": lambda tmp, ids: _checkpoint(tmp, ids).write_bytes(_state_dict(tmp, ids)),
}
NEEDS_TEMPLATE = {"done", "newer", "alembic", "truncated", "wal"} | {k for k in DB_STATES if k.startswith("ckpt-")}

TEMPLATE_SWEEP = 'name = "tiny"\nkind = "freefall"\nseeds = [0]\n[base]\nepisodes = 1\n'
TEMPLATE_BALANCE = """kind = "balance"
paradigm = "planar"
ppo = { num_envs = 4, horizon = 4, minibatch_size = 16, total_steps = 16, hidden = [8], save_interval = 1 }
eval = { episodes = 1, duration_s = 1.0, settle_s = 0.5 }
"""


def build_template(root: Path) -> dict[str, str]:
    """A results database with a done free fall (sweep tiny), a done balancing PPO run and a failed
    clone of the free fall sharing its id's first 3 characters; returns the ids by role."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "tiny.toml").write_text(TEMPLATE_SWEEP)
    (root / "bal.toml").write_text(TEMPLATE_BALANCE)
    runner = CliRunner(env={"BALLBOT_LAB_DB": None})
    cwd = Path.cwd()
    os.chdir(root)
    try:
        for argv in (["sweep", "tiny.toml", "--no-progress"], ["train", "bal.toml"]):
            result = runner.invoke(app, argv, catch_exceptions=False)
            assert result.exit_code == 0, result.output
    finally:
        os.chdir(cwd)
    gc.collect()  # the commands' pooled connections close and leave everything in the main file
    (root / "tiny.toml").unlink()
    (root / "bal.toml").unlink()
    con = sqlite3.connect(root / "results.sqlite")
    try:
        rows = dict(con.execute("SELECT kind, id FROM runs").fetchall())
        ids = {"run": rows["freefall"], "bal": rows["balance"]}
        clone = ids["run"][:3] + ("0" * 13 if ids["run"][3:] != "0" * 13 else "1" * 13)
        columns = [r[1] for r in con.execute("PRAGMA table_info(runs)")]
        others = ", ".join(c for c in columns if c not in ("id", "status"))
        con.execute(
            f"INSERT INTO runs (id, status, {others}) SELECT ?, 'failed', {others} FROM runs WHERE id = ?",
            (clone, ids["run"]),
        )
        con.commit()
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()
    ids["prefix"] = ids["run"][:3]
    ids["root"] = str(root)
    return ids


def prepare(c: Case, tmp: Path, template: dict[str, str] | None) -> list[str]:
    """Lay out `tmp` for case `c`; returns its argv with the template's ids filled in."""
    if c.db in NEEDS_TEMPLATE:
        assert template is not None
        src = Path(template["root"])
        shutil.copy(src / "results.sqlite", tmp / "results.sqlite")
        shutil.copytree(src / "runs", tmp / "runs")
        # run directories are stored as absolute paths: point the copy's at the copied folder
        _sql(tmp / "results.sqlite", f"UPDATE runs SET run_dir = replace(run_dir, '{src}', '{tmp}')")
    if c.db in DB_STATES:
        DB_STATES[c.db](tmp, template or {})
    for name, content in c.files.items():
        path = tmp / name
        if content is DIR:
            path.mkdir()
        elif content is READ_ONLY_DIR:
            path.mkdir()
            path.chmod(0o555)
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(str(content))
    values = {k: v for k, v in (template or {}).items() if k != "root"}
    return [a.format(**values) if "{" in a and len(a) < 100 else a for a in c.argv]


def snapshot(folder: Path) -> dict[str, str]:
    """Every file and folder under `folder`: its bytes' SHA-256, or 'dir'."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    return build_template(tmp_path_factory.mktemp("template"))


def _params() -> list[object]:
    params = []
    for c in CASES:
        marks = []
        if c.xfail:
            marks.append(pytest.mark.xfail(strict=False, reason=c.xfail))
        if c.as_root_ok:
            marks.append(pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder"))
        params.append(pytest.param(c, id=c.id, marks=marks))
    return params


def test_the_corpus_has_about_190_distinct_cases():
    assert len(CASES) >= 190
    assert len({c.id for c in CASES}) == len(CASES)
    assert len({(c.argv, tuple(sorted((k, repr(v)) for k, v in c.files.items())), c.db) for c in CASES}) == len(CASES)


@pytest.mark.parametrize("c", _params())
def test_bad_input_is_refused_in_one_line_and_changes_nothing(c: Case, tmp_path, monkeypatch, request):
    tpl = request.getfixturevalue("template") if c.db in NEEDS_TEMPLATE else None
    work = tmp_path / "work"
    work.mkdir()
    argv = prepare(c, work, tpl)
    monkeypatch.chdir(work)
    before = snapshot(work)
    result = CliRunner(env={"BALLBOT_LAB_DB": None}).invoke(app, argv)
    output, code, exception = result.output, result.exit_code, repr(result.exception)
    escaped = result.exception is not None and not isinstance(result.exception, SystemExit)
    del result  # its exception's frames hold the command's store: let it go, as the process would at exit
    gc.collect()
    assert not escaped, exception
    assert "Traceback" not in output, output
    assert code == 2, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), output
    assert c.phrase.lower() in output.lower(), output
    assert snapshot(work) == before


def test_the_limits_mirror_the_code_they_describe():
    """The memory estimates' constants (in the spec modules, which import no simulator) match the
    jobs and tasks whose sizes they stand for."""
    from ballbot_lab.balance import spec as balance_spec
    from ballbot_lab.balance import task as balance_task
    from ballbot_lab.falls import freefall_job, task
    from ballbot_lab.falls import spec as falls_spec
    from ballbot_lab.humanoid.model import load_fall_model
    from ballbot_lab.humanoid.spec import TRACE_BODIES, PhysicsSpec
    from ballbot_lab.poses import dataset, grid, job
    from ballbot_lab.poses import spec as poses_spec

    assert TRACE_BODIES >= load_fall_model(PhysicsSpec()).model.nbody
    assert falls_spec.FALLS_AT_ONCE == freefall_job.BATCH_SIMS
    assert (falls_spec.OBS_DIM, falls_spec.ACT_DIM) == (task.OBS_DIM, task.ACT_DIM)
    assert (balance_spec.OBS_DIM, balance_spec.ACT_DIM) == (balance_task.OBS_DIM, balance_task.ACT_DIM)
    assert poses_spec.N_POSES == grid.N_POSES and poses_spec.POSES_AT_ONCE == dataset.CHUNK_POSES
    assert poses_spec.TEST_FALLS_AT_ONCE == job.EVAL_BATCH
