"""The physics convergence study: peak F_z of free falls against the timestep and the contact softness.

MuJoCo raises a contact's time constant to at least 2 timesteps, so at 50 Hz (0.02 s) every contact
is at least 0.04 s soft and the peak force about halves. The study runs the same seeded free falls
at several physics rates and contact time constants (free-fall runs, stored like any other, in a
sweep named `physics-convergence-<arms>`), and the table says, per time constant, how much the mean
and the 95th percentile of the per-fall peak F_z move when the timestep is halved. The physics rate
of every humanoid run (`spec.PHYSICS_HZ`) is the lowest rate at which every time constant studied from
0.01 s up to MuJoCo's default 0.02 s has converged (the calibrated one lies there, and a
recalibration may move it within that range).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError
from ballbot_lab.store import results as store_results
from ballbot_lab.store import runs as store_runs
from ballbot_lab.sweep import Sweep, sweep_from_text

TOLERANCE = 0.05
"""Largest relative change of the mean and p95 peak F_z on halving the timestep, for 'converged'."""
RATES_HZ = (100.0, 200.0, 400.0, 800.0, 1600.0)
TIMECONSTS_S = (0.02, 0.01)
MIN_FALLS = 30


def sweep_name(arms: str) -> str:
    return f"physics-convergence-{arms}"


def convergence_sweep(
    arms: str, falls: int, rates: Sequence[float], timeconsts: Sequence[float], seed: int = 0
) -> tuple[Sweep, list[tuple[float, float]]]:
    """The free-fall runs of the study, and the (rate, time constant) pairs left out because the time
    constant is below 2 timesteps there (MuJoCo would clamp it: that is not the physics asked for)."""
    if falls < 1:
        raise UserError(f"--falls must be at least 1, got {falls}")
    if not rates or not timeconsts:
        raise UserError("give at least one rate and one time constant")
    cases, skipped = [], []
    for tc in timeconsts:
        for hz in rates:
            if tc < 2.0 / hz * (1 - 1e-9):
                skipped.append((hz, tc))
                continue
            cases.append(f"[[cases]]\nphysics = {{ hz = {float(hz)!r}, contact_timeconst = {float(tc)!r} }}\n")
    if not cases:
        raise UserError("every (rate, time constant) pair has a time constant below 2 timesteps")
    text = (
        f'name = "{sweep_name(arms)}"\nkind = "freefall"\nseeds = [{seed}]\n\n'
        f'[base]\narms = "{arms}"\nepisodes = {falls}\n\n' + "\n".join(cases)
    )
    return sweep_from_text(text, f"<physics convergence --arms {arms}>"), skipped


def convergence_results(s: Session, arms: str) -> pd.DataFrame:
    """Per stored (rate, time constant) of the study: falls, mean, p95, worst and best peak F_z (N)."""
    runs = store_runs.list_runs(s, sweep=sweep_name(arms), status="done", kind="freefall")
    episodes = store_results.freefall_episodes(s, [r.id for r in runs])
    rows = []
    for r in runs:
        physics = r.spec["spec"]["physics"]
        fz = np.array([e.max_fz for e in episodes.get(r.id, []) if not e.flagged])
        if not len(fz):
            continue
        rows.append(
            {
                "hz": float(physics["hz"]),
                "timeconst": float(physics["contact_timeconst"]),
                "falls": len(fz),
                "mean": float(fz.mean()),
                "p95": float(np.percentile(fz, 95)),
                "worst": float(fz.max()),
                "best": float(fz.min()),
            }
        )
    frame = pd.DataFrame(rows, columns=["hz", "timeconst", "falls", "mean", "p95", "worst", "best"])
    return frame.sort_values(["timeconst", "hz"], ascending=[False, True]).reset_index(drop=True)


def with_changes(results: pd.DataFrame) -> pd.DataFrame:
    """`results` plus the relative change of mean and p95 from each rate to twice that rate (NaN when
    twice the rate was not run) and whether both stay within `TOLERANCE`."""
    out = results.copy()
    out["d_mean"] = np.nan
    out["d_p95"] = np.nan
    for i, row in out.iterrows():
        finer = out[(out["timeconst"] == row["timeconst"]) & np.isclose(out["hz"], 2 * row["hz"])]
        if len(finer):
            out.loc[i, "d_mean"] = finer["mean"].iloc[0] / row["mean"] - 1
            out.loc[i, "d_p95"] = finer["p95"].iloc[0] / row["p95"] - 1
    out["converged"] = (out["d_mean"].abs() <= TOLERANCE) & (out["d_p95"].abs() <= TOLERANCE)
    return out


def converged_rate(changes: pd.DataFrame, timeconst: float) -> float | None:
    """The lowest rate at which `timeconst` has converged (halving the timestep from there moves mean
    and p95 by at most `TOLERANCE`), None if none has."""
    at = changes[np.isclose(changes["timeconst"], timeconst) & changes["d_mean"].notna()].sort_values("hz")
    ok = at[at["converged"]]
    return float(ok["hz"].iloc[0]) if len(ok) else None


def convergence_table(
    results: pd.DataFrame, arms: str, skipped: Sequence[tuple[float, float]] = ()
) -> tuple[str, pd.DataFrame, list[str]]:
    """(title, frame, notes) of the study, in kN, for `report`-style rendering."""
    changes = with_changes(results)

    def pct(v: float) -> str:
        return "-" if np.isnan(v) else f"{100 * v:+.1f} %"

    frame = pd.DataFrame(
        {
            "Contact time constant [s]": [f"{v:g}" for v in changes["timeconst"]],
            "Physics [Hz]": [f"{v:g}" for v in changes["hz"]],
            "Timestep [ms]": [f"{1000 / v:g}" for v in changes["hz"]],
            "Falls": changes["falls"],
            "Mean peak F_z [kN]": [f"{v / 1e3:.2f}" for v in changes["mean"]],
            "p95 [kN]": [f"{v / 1e3:.2f}" for v in changes["p95"]],
            "Best-worst [kN]": [f"{b / 1e3:.2f}-{w / 1e3:.2f}" for b, w in zip(changes["best"], changes["worst"])],
            "Mean on halving dt": [pct(v) for v in changes["d_mean"]],
            "p95 on halving dt": [pct(v) for v in changes["d_p95"]],
        }
    )
    notes = [
        f"Free falls of arms {arms}, the same seeded starts at every rate; 'on halving dt': the change "
        f"from this rate to twice it (converged: both within {TOLERANCE:.0%})."
    ]
    for tc in changes["timeconst"].unique():
        rate = converged_rate(changes, tc)
        notes.append(
            f"{tc:g} s: converged from {rate:g} Hz."
            if rate is not None
            else f"{tc:g} s: no rate studied has converged; add a higher rate."
        )
    if len(changes) and changes["falls"].min() < MIN_FALLS:
        notes.append(f"Fewer than {MIN_FALLS} falls per cell: the changes are within noise of each other.")
    for hz, tc in skipped:
        notes.append(f"Not run: {tc:g} s at {hz:g} Hz (below 2 timesteps, MuJoCo would clamp it to {2 / hz:g} s).")
    return f"Physics convergence: peak F_z against the timestep, arms {arms}", frame, notes


def convergence_figure(results: pd.DataFrame, arms: str) -> Figure:
    """Mean and p95 peak F_z against the timestep, one line per contact time constant."""
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    for tc, group in results.groupby("timeconst", sort=False):
        dt = 1000 / group["hz"]
        (line,) = ax.plot(dt, group["mean"] / 1e3, "o-", label=f"mean, {tc:.3g} s")
        ax.plot(dt, group["p95"] / 1e3, "s--", color=line.get_color(), label=f"p95, {tc:.3g} s")
    ax.set_xscale("log")
    ticks = sorted({1000 / hz for hz in results["hz"]}, reverse=True)
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.invert_xaxis()
    ax.set_xlabel("physics timestep [ms]")
    ax.set_ylabel("peak F_z per fall [kN]")
    n = int(results["falls"].min()) if len(results) else 0
    ax.set_title(
        f"Free falls, arms {arms} ({n} falls per point): peak F_z vs timestep\none colour per contact time constant",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig
