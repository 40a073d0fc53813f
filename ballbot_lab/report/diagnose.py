"""`diagnose`: one chapter 3 policy run seen from inside. Where and when its test falls' peak F_z
lands (against the free fall from the same starts), how often its actions saturate, how its action
std and reward terms went during training, and its worst test fall on film.

Everything comes from the run's metric rows (docs/metrics.md, docs/training.md) and its run
directory. The functions from rows to DataFrames and from DataFrames to figures are pure; the
figures are built on an Agg canvas as in `figures`, so pyplot is never touched. Two functions have
effects: `diagnosis_input` reads the database and `diagnose` replays and renders the worst fall
(`falls.replay.replay_policy`, `render`), which it skips with a note where offscreen rendering is
unavailable.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator
from sqlalchemy.orm import Session

from ballbot_lab import render
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.results import ReplayRequest
from ballbot_lab.experiments import spec_from_json
from ballbot_lab.falls.replay import replay_policy
from ballbot_lab.falls.rewards import TERMS
from ballbot_lab.falls.spec import PolicySpec
from ballbot_lab.humanoid import constants as C
from ballbot_lab.humanoid.model import load_fall_model
from ballbot_lab.report.format import Report
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs

Rows = Sequence[tuple[str, int, float]]
Cell = str | float | int | None

POLICY, FREE = "policy", "free fall"
CONTROLLERS = (POLICY, FREE)
_PREFIXES = {POLICY: "eval", FREE: "free"}
_COLORS = {POLICY: "tab:blue", FREE: "tab:gray"}

FIGURES = ("peak_body", "peak_time", "saturation", "action_std", "reward_terms", "film_strip")
"""The figures `diagnose` draws, by file stem; a run without training has no action std or reward terms."""

FINAL_SHARE = 0.1
"""The reward terms' final size: their mean over this share of the last iterations (at least one)."""

STRIP_FRAMES = 8
STRIP_SIZE = (320, 240)
"""Width and height of one film-strip frame in pixels."""

EPISODE_COLUMNS = ("controller", "episode", "max_fz", "body_id", "body", "time_s")


@dataclass(frozen=True)
class DiagnosisInput:
    """What `diagnose` reads of one done policy run: its record, spec, the test configuration
    chosen and every metric row."""

    record: store_runs.RunRecord
    spec: PolicySpec
    test: str
    tests: tuple[str, ...]
    """The test configurations the run's evaluation stored."""
    rows: tuple[tuple[str, int, float], ...]


@dataclass(frozen=True)
class FilmStrip:
    """One row of the film-strip figure: the frames side by side and the time of each."""

    label: str
    image: np.ndarray
    times: tuple[float, ...]
    frame_width: int
    peak: int | None = None
    """Which frame shows the moment of the peak F_z."""


@dataclass(frozen=True)
class Diagnosis:
    """The table and figures of one run; `figures` maps a file stem of `FIGURES` to its figure."""

    report: Report
    figures: dict[str, Figure]
    worst_episode: int | None


# ---------------------------------------------------------------------- reading the run
def diagnosis_input(s: Session, run: str, test_arms: str | None = None) -> DiagnosisInput:
    """The run `run` (id or unique prefix) and its rows, or a UserError saying why it cannot be
    diagnosed: unknown, not a policy run, not done, not tested on `test_arms`, or evaluated before
    the rows diagnose reads existed."""
    record = store_runs.resolve_run(s, run)
    if record.kind != PolicySpec.kind:
        raise UserError(f"run {record.id} is a {record.kind} run; diagnose is for chapter 3 policy runs")
    if record.status != "done":
        raise UserError(f"run {record.id} is {record.status}; diagnose needs a done run (finish it: sweep or train)")
    spec = spec_from_json(json.dumps(record.spec))
    assert isinstance(spec, PolicySpec)
    rows = tuple(store_results.get_metrics(s, record.id))
    keys = {key for key, _, _ in rows}
    stored = [k.split("/")[1] for k in sorted(keys) if k.startswith("eval/") and k.endswith("/episodes")]
    tests = tuple(dict.fromkeys([t for t in spec.test_arms if t in stored] + stored))
    if not tests:
        raise UserError(f"run {record.id} has no evaluation rows: evaluate it again: ballbot-lab evaluate {record.id}")
    test = test_arms or tests[0]
    if test not in tests:
        raise UserError(f"--test-arms {test!r}: run {record.id} was tested on {', '.join(tests)}")
    if f"eval/{test}/saturation" not in keys:
        raise UserError(
            f"run {record.id} was evaluated before diagnose's rows (peak body and time, saturation) existed: "
            f"evaluate it again: ballbot-lab evaluate {record.id}"
        )
    return DiagnosisInput(record, spec, test, tests, rows)


def check_writable_folder(path: Path) -> None:
    """Raise a UserError naming `--out` unless `path` is a folder we may write in, or one we may
    create (its nearest existing ancestor is a writable folder). Nothing is created."""
    probe = path.absolute()
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise UserError(f"--out {path}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UserError(f"--out {path}: {probe} is not writable")


# ---------------------------------------------------------------------- rows -> frames
def series(rows: Rows, key: str) -> pd.Series:
    """The rows of one key as values indexed by step (episode, iteration or joint), in step order."""
    found = sorted((step, value) for k, step, value in rows if k == key)
    return pd.Series([v for _, v in found], index=pd.Index([st for st, _ in found], name="step"), dtype=float)


def peak_episodes(rows: Rows, test: str, body_names: Mapping[int, str]) -> pd.DataFrame:
    """One row per unflagged test fall of `test` and controller (policy, free fall): its max F_z,
    the MuJoCo body id and name that carried it and its time from the fall's start
    (columns `EPISODE_COLUMNS`)."""
    parts = []
    for controller in CONTROLLERS:
        key = f"{_PREFIXES[controller]}/{test}/episode_max_fz"
        frame = pd.DataFrame(
            {"max_fz": series(rows, key), "body_id": series(rows, f"{key}_body"), "time_s": series(rows, f"{key}_time")}
        ).dropna()
        frame["body_id"] = frame["body_id"].astype(int)
        frame["body"] = [body_names.get(int(b), f"body {int(b)}") for b in frame["body_id"]]
        frame["controller"] = controller
        parts.append(frame.rename_axis("episode").reset_index())
    return pd.concat(parts, ignore_index=True)[list(EPISODE_COLUMNS)]


def body_counts(episodes: pd.DataFrame) -> pd.DataFrame:
    """Test falls whose peak F_z lands on each body (rows, in model order), per controller (columns)."""
    order = episodes.sort_values("body_id").drop_duplicates("body")["body"].tolist()
    counts = pd.crosstab(episodes["body"], episodes["controller"])
    return counts.reindex(index=order, columns=list(CONTROLLERS), fill_value=0).fillna(0).astype(int)


def saturation_by_joint(rows: Rows, test: str) -> pd.Series:
    """The policy's saturation rate on the test falls of `test` per arm joint (`ARM_JOINTS` order)."""
    per_joint = series(rows, f"eval/{test}/saturation_joint")
    return pd.Series(per_joint.to_numpy(), index=[C.ARM_JOINTS[int(j)] for j in per_joint.index], dtype=float)


def training_curve(rows: Rows, key: str) -> pd.Series:
    """The training curve `train/<key>` indexed by iteration (empty for a run without training)."""
    return series(rows, f"train/{key}").rename_axis("iteration")


def reward_term_sizes(rows: Rows) -> pd.DataFrame:
    """|mean of each reward term| per control step, one column per term (`falls.rewards.TERMS`
    order), indexed by iteration. Every term has one sign (a negative weight times a non-negative
    quantity), so this is also the mean of |term|."""
    stored = {k.removeprefix("train/reward/") for k, _, _ in rows if k.startswith("train/reward/")} - {"mean"}
    terms = [t for t in TERMS if t in stored] + sorted(stored - set(TERMS))
    frame = pd.DataFrame({t: training_curve(rows, f"reward/{t}").abs() for t in terms})
    return frame.rename_axis("iteration")


def final_reward_sizes(sizes: pd.DataFrame, share: float = FINAL_SHARE) -> pd.DataFrame:
    """Each term's final size (mean over the last `share` of the iterations) and its share of the
    sum of all terms' sizes, in per cent (columns term, iterations (the window), of_iterations,
    mean_abs, share_pct)."""
    if sizes.empty:
        return pd.DataFrame(columns=["term", "iterations", "of_iterations", "mean_abs", "share_pct"])
    window = max(1, math.ceil(len(sizes) * share))
    final = sizes.tail(window).mean()
    total = float(final.sum())
    pct = final / total * 100.0 if total > 0 else final * np.nan
    return pd.DataFrame(
        {
            "term": final.index,
            "iterations": window,
            "of_iterations": len(sizes),
            "mean_abs": final.to_numpy(),
            "share_pct": pct.to_numpy(),
        }
    )


def worst_episode(episodes: pd.DataFrame) -> int | None:
    """The policy's test fall with the largest max F_z (None when every one was flagged)."""
    policy = episodes[episodes["controller"] == POLICY]
    if policy.empty:
        return None
    return int(policy["episode"].to_numpy()[np.argmax(policy["max_fz"].to_numpy())])


# ---------------------------------------------------------------------- the table
def diagnosis_report(
    inp: DiagnosisInput,
    episodes: pd.DataFrame,
    saturation: float,
    per_joint: pd.Series,
    action_std: pd.Series,
    final_sizes: pd.DataFrame,
    notes: Sequence[str] = (),
) -> Report:
    """The table: quantity, policy, free fall; its CSV numbers are one row per quantity with a
    machine name (`key`), a unit and the values."""
    numbers: list[tuple[str, str, str, Cell, Cell]] = []  # key, label, unit, policy, free

    def add(key: str, label: str, unit: str, policy: Cell, free: Cell = None) -> None:
        numbers.append((key, label, unit, policy, free))

    by = {c: episodes[episodes["controller"] == c] for c in CONTROLLERS}
    add("falls", "test falls (unflagged)", "", len(by[POLICY]), len(by[FREE]))
    add("mean_max_fz", "mean max F_z", "N", *(_mean(by[c]["max_fz"]) for c in CONTROLLERS))
    modes = {c: _mode(by[c]) for c in CONTROLLERS}
    add("peak_body", "peak F_z body, most often", "", *(modes[c][0] for c in CONTROLLERS))
    add("peak_body_falls", "... its share of the falls", "%", *(modes[c][1] for c in CONTROLLERS))
    add("peak_bodies", "distinct peak F_z bodies", "", *(int(by[c]["body"].nunique()) for c in CONTROLLERS))
    add("peak_time_median", "peak F_z time, median", "s", *(_median(by[c]["time_s"]) for c in CONTROLLERS))
    add("peak_time_min", "peak F_z time, earliest", "s", *(_min(by[c]["time_s"]) for c in CONTROLLERS))
    add("peak_time_max", "peak F_z time, latest", "s", *(_max(by[c]["time_s"]) for c in CONTROLLERS))
    add("saturation", "action saturation (|a| >= 1)", "%", saturation * 100.0)
    if (per_joint > 0).any():
        joint = str(per_joint.idxmax())
        add("most_saturated_joint", "most saturated joint", "", joint)
        add("most_saturated_joint_rate", "... its saturation", "%", float(per_joint[joint]) * 100.0)
    if len(action_std):
        add("action_std_first", "action std, first iteration", "std", float(action_std.iloc[0]))
        add("action_std_last", "action std, last iteration", "std", float(action_std.iloc[-1]))
    for term, size, share in zip(*(final_sizes[c].tolist() for c in ("term", "mean_abs", "share_pct"))):
        add(f"reward_{term}", f"reward term {term}: final |mean| per step", "", float(size))
        add(f"reward_{term}_share", f"reward term {term}: share of all terms", "%", float(share))

    frame = pd.DataFrame(
        [
            (f"{label} [{unit}]" if unit in ("N", "s", "%") else label, _cell(policy, unit), _cell(free, unit))
            for _, label, unit, policy, free in numbers
        ],
        columns=["quantity", POLICY, FREE],
    )
    numeric = pd.DataFrame(
        [(key, "" if unit == "std" else unit, policy, free) for key, _, unit, policy, free in numbers],
        columns=["key", "unit", "policy", "free"],
    )
    spec, record = inp.spec, inp.record
    title = f"Diagnostics of run {record.id}: {spec.method}, trained on {spec.arms}, tested on {inp.test}"
    base_notes = [
        "Peak F_z: each unflagged test fall's largest floor F_z on a counted body, its body and its time "
        "from the start of the fall; the free fall starts from the same states (docs/metrics.md).",
        "Saturation: share of the deterministic policy's action components with |a| >= 1 before clipping.",
    ]
    if len(final_sizes):
        window, total = (int(final_sizes[c].iloc[0]) for c in ("iterations", "of_iterations"))
        base_notes.append(
            "Reward terms: |mean term| per robot and control step during training; final = the mean over the "
            f"last {window} of {total} iterations; shares of the sum of all terms' final sizes."
        )
    if len(inp.tests) > 1:
        base_notes.append(f"Also tested on {', '.join(t for t in inp.tests if t != inp.test)}: see --test-arms.")
    return Report(title, frame, [*base_notes, *notes], numbers=numeric)


def _mean(x: pd.Series) -> float:
    return float(x.mean()) if len(x) else math.nan


def _median(x: pd.Series) -> float:
    return float(x.median()) if len(x) else math.nan


def _min(x: pd.Series) -> float:
    return float(x.min()) if len(x) else math.nan


def _max(x: pd.Series) -> float:
    return float(x.max()) if len(x) else math.nan


def _mode(episodes: pd.DataFrame) -> tuple[str | None, float]:
    """The body that carries the peak F_z most often (a tie: the first in model order) and its
    share of the falls in per cent."""
    if episodes.empty:
        return None, math.nan
    names = dict(zip(episodes["body_id"].tolist(), episodes["body"].tolist()))
    ids, counts = np.unique(episodes["body_id"].to_numpy(), return_counts=True)  # ids ascending
    best = int(np.argmax(counts))
    return str(names[int(ids[best])]), float(counts[best]) / len(episodes) * 100.0


def _cell(value: Cell, unit: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    v = float(value)
    if unit == "N":
        return f"{v:.0f}"
    if unit in ("s", "std"):
        return f"{v:.3f}"
    if unit == "%":
        return "< 0.1" if 0 < v < 0.05 else f"{v:.1f}"
    return f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


# ---------------------------------------------------------------------- figures
def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def peak_body_figure(counts: pd.DataFrame, title: str) -> Figure:
    """Horizontal bars: per body (model order, top to bottom), the test falls whose peak F_z it
    carried, policy beside free fall."""
    fig = _figure(8.0, 1.2 + 0.35 * max(3, len(counts)))
    ax = fig.subplots()
    y = np.arange(len(counts))
    height = 0.4
    for k, controller in enumerate(CONTROLLERS):
        n = int(counts[controller].sum())
        ax.barh(
            y + (k - 0.5) * height,
            counts[controller],
            height=height,
            color=_COLORS[controller],
            label=f"{controller} ({n} falls)",
        )
    ax.set_yticks(y, counts.index.tolist(), fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("test falls whose peak F_z lands on the body")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(axis="x", color="0.9")
    ax.set_axisbelow(True)
    fig.legend(fontsize=8, loc="outside right upper")
    ax.set_title(title, fontsize=9)
    if counts.empty:
        _empty(ax, "no unflagged test fall")
    return fig


def peak_time_figure(episodes: pd.DataFrame, title: str) -> Figure:
    """Left: the distribution of the peak's time from the start of the fall, policy and free fall
    (dashed: medians). Right: each fall's peak F_z against its time, a grey line joining the policy's
    fall to the free fall from the same start."""
    fig = _figure(11.0, 4.0)
    left, right = fig.subplots(1, 2)
    times = episodes["time_s"].to_numpy()
    bins = np.linspace(times.min(), times.max() + 1e-9, min(20, max(5, len(times) // 2)) + 1) if len(times) else 10
    for controller in CONTROLLERS:
        part = episodes[episodes["controller"] == controller]
        if part.empty:
            continue
        left.hist(
            part["time_s"], bins=bins, histtype="step", linewidth=1.5, color=_COLORS[controller], label=controller
        )
        left.axvline(float(part["time_s"].median()), color=_COLORS[controller], linestyle="--", linewidth=1.0)
        right.scatter(part["time_s"], part["max_fz"], s=18, color=_COLORS[controller], label=controller, zorder=3)
    paired = episodes.pivot_table(index="episode", columns="controller", values=["time_s", "max_fz"])
    for episode in paired.index:
        row = paired.loc[episode]
        if all((m, c) in row.index and not np.isnan(row[(m, c)]) for m in ("time_s", "max_fz") for c in CONTROLLERS):
            right.plot(
                [row[("time_s", FREE)], row[("time_s", POLICY)]],
                [row[("max_fz", FREE)], row[("max_fz", POLICY)]],
                color="0.8",
                linewidth=0.8,
                zorder=1,
            )
    left.set_xlabel("time of the peak F_z from the start of the fall [s]")
    left.set_ylabel("test falls")
    left.yaxis.set_major_locator(MaxNLocator(integer=True))
    right.set_xlabel("time of the peak F_z [s]")
    right.set_ylabel("peak F_z [N]")
    for ax in (left, right):
        ax.grid(color="0.93")
        if len(times):
            ax.legend(fontsize=8)
        else:
            _empty(ax, "no unflagged test fall")
    fig.suptitle(title, fontsize=9)
    return fig


def saturation_figure(per_joint: pd.Series, overall: float, title: str) -> Figure:
    """Bars: per arm joint, the share of the test falls' control steps at which the policy's action
    had |a| >= 1 before clipping; dashed: over all joints."""
    fig = _figure(9.0, 4.0)
    ax = fig.subplots()
    x = np.arange(len(per_joint))
    ax.bar(x, per_joint.to_numpy(), color=_COLORS[POLICY])
    if not math.isnan(overall):
        ax.axhline(overall, color="black", linestyle="--", linewidth=1.0, label=f"all joints: {overall:.1%}")
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xticks(x, per_joint.index.tolist(), rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel("saturated share of control steps")
    ax.grid(axis="y", color="0.93")
    ax.set_axisbelow(True)
    ax.set_title(title, fontsize=9)
    return fig


def action_std_figure(action_std: pd.Series, title: str) -> Figure:
    """The policy's (state-independent, mean over joints) action std at each training iteration."""
    fig = _figure(7.0, 3.6)
    ax = fig.subplots()
    ax.plot(action_std.index, action_std.to_numpy(), color=_COLORS[POLICY], marker="." if len(action_std) < 30 else "")
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("action std")
    ax.grid(color="0.93")
    ax.set_title(title, fontsize=9)
    return fig


def reward_terms_figure(sizes: pd.DataFrame, title: str) -> Figure:
    """|mean term| per control step of each reward term against the iteration (log scale; a term
    that is zero throughout is named, not drawn), with the sum of all terms."""
    fig = _figure(7.5, 4.0)
    ax = fig.subplots()
    zero = [t for t in sizes.columns if not (sizes[t] > 0).any()]
    for term in sizes.columns:
        if term not in zero:
            ax.plot(sizes.index, sizes[term].where(sizes[term] > 0), label=term, linewidth=1.2)
    total = sizes.sum(axis=1)
    if (total > 0).any():
        ax.plot(sizes.index, total.where(total > 0), color="black", linestyle="--", linewidth=1.0, label="all terms")
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("|mean term| per robot and control step")
    ax.grid(color="0.93", which="both")
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=8, title=f"zero throughout: {', '.join(zero)}" if zero else None, title_fontsize=7)
    ax.set_title(title, fontsize=9)
    return fig


def film_strip_figure(strips: Sequence[FilmStrip], title: str) -> Figure:
    """One row per strip (policy, free fall): its frames with their times, the peak's frame marked."""
    first = strips[0].image
    width = 14.0
    fig = _figure(width, 0.6 + len(strips) * width * first.shape[0] / first.shape[1] + 0.5 * len(strips))
    axes = np.atleast_1d(fig.subplots(len(strips), 1))
    for ax, strip in zip(axes, strips):
        ax.imshow(strip.image)
        step = strip.frame_width + render.SEPARATOR_PX
        centers = [k * step + strip.frame_width / 2 for k in range(len(strip.times))]
        labels = [f"{t:.2f} s" + ("\npeak F_z" if k == strip.peak else "") for k, t in enumerate(strip.times)]
        ax.set_xticks(centers, labels, fontsize=8)
        if strip.peak is not None:
            corner = (strip.peak * step - 0.5, -0.5)
            ax.add_patch(
                Rectangle(
                    corner, strip.frame_width, strip.image.shape[0], fill=False, edgecolor="tab:red", linewidth=1.5
                )
            )
        ax.set_yticks([])
        ax.set_ylabel(strip.label, fontsize=9)
        for side in ("top", "right", "left"):
            ax.spines[side].set_visible(False)
    fig.suptitle(title, fontsize=9)
    return fig


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


# ---------------------------------------------------------------------- replay and render
def strip_picks(steps: int, n: int, peak: int | None) -> list[int]:
    """`n` evenly spaced frame indices of `steps` frames (first and last included), the one nearest
    `peak` moved onto it."""
    picks = np.unique(np.round(np.linspace(0, steps - 1, max(1, min(n, steps)))).astype(int))
    if peak is not None and len(picks) > 2:
        peak = int(np.clip(peak, 0, steps - 1))
        inner = np.arange(1, len(picks) - 1)  # the first and last frame stay: they set the camera
        j = inner[np.argmin(np.abs(picks[inner] - peak))]
        picks[j] = peak
    return sorted(set(picks.tolist()))


def worst_fall_strips(inp: DiagnosisInput, run_dir: Path, episode: int, episodes: pd.DataFrame) -> list[FilmStrip]:
    """Test fall `episode` of the run, replayed with its controller and as the free fall from the
    same start (`falls.replay.replay_policy`), rendered offscreen as film strips. Raises
    `render.RenderError` where offscreen rendering is unavailable."""
    # The stored rows may come from `evaluate --episodes/--test-arms`, beyond the spec's own.
    ev = inp.spec.eval
    spec = dataclasses.replace(
        inp.spec,
        eval=dataclasses.replace(ev, episodes=max(ev.episodes, episode + 1), test_arms=(inp.test,)),
    )
    width, height = STRIP_SIZE
    strips = []
    for controller in CONTROLLERS:
        request = ReplayRequest(inp.record.id, inp.record.status, episode, inp.test, controller == FREE)
        replay = replay_policy(spec, run_dir, request)
        row = episodes[(episodes["controller"] == controller) & (episodes["episode"] == episode)]
        # qpos[0] is the start; the accumulator's step s is the state after s + 1 physics steps
        peak = int(round(float(row["time_s"].iloc[0]) / replay.frame_dt)) + 1 if len(row) else None
        picks = strip_picks(len(replay.qpos), STRIP_FRAMES, peak)
        frames = render.render_frames(replay.model, replay.qpos[picks], width=width, height=height)
        strips.append(
            FilmStrip(
                controller,
                render.film_strip(frames, n=len(picks)),
                tuple(p * replay.frame_dt for p in picks),
                width,
                picks.index(peak) if peak in picks else None,
            )
        )
    return strips


def diagnose(inp: DiagnosisInput, run_dir: Path, *, film: bool = True) -> Diagnosis:
    """The table and figures of `inp`'s run; `film=False` leaves out the film strip (no replay)."""
    fm = load_fall_model(inp.spec.physics)
    names = dict(zip(fm.body_ids.tolist(), fm.body_names))
    rows, test = inp.rows, inp.test
    where = f"run {inp.record.id[:12]}, {inp.spec.method}, tested on {test}"
    episodes = peak_episodes(rows, test, names)
    per_joint = saturation_by_joint(rows, test)
    overall = float(series(rows, f"eval/{test}/saturation").iloc[0])
    action_std = training_curve(rows, "policy/action_std")
    sizes = reward_term_sizes(rows)
    figures = {
        "peak_body": peak_body_figure(body_counts(episodes), f"Where the peak F_z lands ({where})"),
        "peak_time": peak_time_figure(episodes, f"When the peak F_z comes ({where})"),
        "saturation": saturation_figure(per_joint, overall, f"Action saturation on the test falls ({where})"),
    }
    notes = []
    if len(action_std):
        figures["action_std"] = action_std_figure(action_std, f"Action std during training (run {inp.record.id[:12]})")
    if not sizes.empty:
        figures["reward_terms"] = reward_terms_figure(sizes, f"Reward terms during training (run {inp.record.id[:12]})")
    if action_std.empty and sizes.empty:
        notes.append(f"No training curves: the controller is {inp.spec.controller} (no action std or reward terms).")
    worst = worst_episode(episodes)
    if film and worst is not None:
        try:
            strips = worst_fall_strips(inp, run_dir, worst, episodes)
        except (render.RenderError, FileNotFoundError) as err:
            notes.append(f"Film strip skipped: {err}")
        else:
            peak = episodes[(episodes["controller"] == POLICY) & (episodes["episode"] == worst)].iloc[0]
            figures["film_strip"] = film_strip_figure(
                strips,
                f"Worst test fall: fall {worst} of {test} ({where}); policy peak F_z {peak['max_fz']:.0f} N on "
                f"{peak['body']} at {peak['time_s']:.3f} s",
            )
    report = diagnosis_report(inp, episodes, overall, per_joint, action_std, final_reward_sizes(sizes), notes=notes)
    return Diagnosis(report, figures, worst)
