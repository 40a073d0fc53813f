"""Calibration: fit the stand-in model's unknowns to the thesis' Free Fall rows (docs/model.md).

Our robot is not the thesis' (its Miroki is proprietary), and the thesis is silent on what sets the
size of every contact force: how soft the floor contact is and how a fall starts. Its Free Fall rows
(Tables 3.5-3.8) are measurements of both: for each of the four arm configurations the max F_z of
the worst and of the best of its test falls, the mean and the 95th percentile of the per-fall max
F_z, 16 cells. We choose the unknowns that reproduce them:

- `contact_timeconst`, `contact_dampratio`: every robot geom's solref (`PhysicsSpec`);
- `heading_centre_deg`, `heading_spread_deg`: the fall direction, uniform in centre +- spread
  (`FallInit.heading_min_deg / heading_max_deg`); the thesis' falls have a direction the physics
  picks (its left_bent and right_bent rows differ), so it is fitted, not spread over 360 deg;
- `tilt_min_deg`, `tilt_span_deg`: the initial tilt, uniform in [min, min + span];
- `bent_shoulder_deg`, `bent_elbow_deg`: the pose of a bent arm, which the thesis does not give
  (only that the four configurations are "extreme" ones), within the joints' ranges.

Objective: the mean over the cells of ln(ours / thesis)^2, i.e. the squared relative error on a
log scale, so a 10 % miss costs the same on a 2 kN cell as on an 8 kN one. Every trial simulates the
same seeded falls (common random numbers), which makes the objective a deterministic function of the
parameters. Minimised by Optuna's TPE sampler (multivariate, seeded), starting from the shipped
calibration; the best parameters are then measured again on more falls, and those residuals are the
ones stored and reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ballbot_lab.core import thesis
from ballbot_lab.core.errors import UserError
from ballbot_lab.core.versions import versions
from ballbot_lab.falls.freefall_job import simulate
from ballbot_lab.falls.spec import FreeFallSpec
from ballbot_lab.humanoid import calibration_file
from ballbot_lab.humanoid.metrics import METRICS, five_metrics
from ballbot_lab.humanoid.spec import ARM_CONFIGURATIONS, FallInit, PhysicsSpec
from ballbot_lab.store.calibrations import CalibrationRecord, now

CELL_METRICS = ("max_fz_worst_env", "max_fz_best_env", "mean_max_fz", "p95_max_fz")
"""The four cells of a Free Fall row that a calibration fits (max ||F|| equals the worst F_z there)."""
TARGETS = ("thesis",)


@dataclass(frozen=True)
class Parameter:
    """One fitted unknown and its search range."""

    name: str
    low: float
    high: float
    log: bool = False
    doc: str = ""


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("contact_timeconst", 0.005, 0.04, log=True, doc="contact time constant, s (solref[0])"),
    Parameter("contact_dampratio", 0.2, 2.0, log=True, doc="contact damping ratio (solref[1])"),
    Parameter("heading_centre_deg", 0.0, 360.0, doc="centre of the fall direction, deg (0 forward, 90 left)"),
    Parameter("heading_spread_deg", 0.0, 180.0, doc="half-width of the fall direction, deg"),
    Parameter("tilt_min_deg", 0.5, 8.0, doc="smallest initial tilt, deg"),
    Parameter("tilt_span_deg", 0.0, 6.0, doc="initial tilt range above the smallest, deg"),
    Parameter("bent_shoulder_deg", -90.0, 0.0, doc="shoulder sagittal angle of a bent arm, deg"),
    Parameter("bent_elbow_deg", 20.0, 140.0, doc="elbow angle of a bent arm, deg"),
)
PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)

Cells = dict[tuple[str, str], float]
"""(arm configuration, metric) -> newtons."""


def thesis_cells() -> Cells:
    """The 16 cells of the thesis' Free Fall rows (Tables 3.5-3.8)."""
    return {(arms, m): thesis.FREE_FALL[arms][METRICS.index(m)] for arms in ARM_CONFIGURATIONS for m in CELL_METRICS}


def params_of(physics: PhysicsSpec, init: FallInit) -> dict[str, float]:
    """The fitted parameters as a spec states them."""
    centre = (init.heading_min_deg + init.heading_max_deg) / 2
    return {
        "contact_timeconst": physics.contact_timeconst,
        "contact_dampratio": physics.contact_dampratio,
        "heading_centre_deg": centre,
        "heading_spread_deg": (init.heading_max_deg - init.heading_min_deg) / 2,
        "tilt_min_deg": init.tilt_min_deg,
        "tilt_span_deg": init.tilt_max_deg - init.tilt_min_deg,
        "bent_shoulder_deg": init.bent_shoulder_deg,
        "bent_elbow_deg": init.bent_elbow_deg,
    }


def spec_sections(params: Mapping[str, float], physics: PhysicsSpec, init: FallInit) -> tuple[PhysicsSpec, FallInit]:
    """`physics` and `init` with the fitted parameters put in."""
    centre, spread = params["heading_centre_deg"], params["heading_spread_deg"]
    physics = replace(
        physics,
        contact_timeconst=float(params["contact_timeconst"]),
        contact_dampratio=float(params["contact_dampratio"]),
    )
    init = replace(
        init,
        heading_min_deg=float(centre - spread),
        heading_max_deg=float(centre + spread),
        tilt_min_deg=float(params["tilt_min_deg"]),
        tilt_max_deg=float(params["tilt_min_deg"] + params["tilt_span_deg"]),
        bent_shoulder_deg=float(params["bent_shoulder_deg"]),
        bent_elbow_deg=float(params["bent_elbow_deg"]),
    )
    return physics, init


def measure(
    physics: PhysicsSpec, init: FallInit, falls: int, seed: int, configurations: Sequence[str], nthread: int = 0
) -> tuple[Cells, int]:
    """The Free Fall cells of `configurations`, each over `falls` seeded falls; (cells, falls flagged)."""
    cells: Cells = {}
    flagged = 0
    for arms in configurations:
        spec = FreeFallSpec(arms=arms, episodes=falls, seed=seed, physics=physics, init=init)
        spec.validate("calibration")
        rows, _, _ = simulate(spec, nthread)
        good = [r for r in rows if not r.flagged]
        flagged += len(rows) - len(good)
        if not good:
            raise RuntimeError(f"every {arms} fall was flagged at {physics}")
        values = five_metrics([r.max_force_norm for r in good], [r.max_fz for r in good])
        cells.update({(arms, m): values[m] for m in CELL_METRICS})
    return cells, flagged


def objective(ours: Cells, target: Cells) -> float:
    """Mean over the target's cells of ln(ours / target)^2."""
    return float(np.mean([math.log(ours[key] / value) ** 2 for key, value in target.items()]))


@dataclass(frozen=True)
class Residual:
    configuration: str
    metric: str
    target: float
    ours: float

    @property
    def relative_error(self) -> float:
        return (self.ours - self.target) / self.target


@dataclass(frozen=True)
class CalibrationResult:
    """The best parameters, the objective and residuals measured again with `final_falls` falls."""

    params: dict[str, float]
    physics: PhysicsSpec
    init: FallInit
    objective: float
    search_objective: float
    residuals: list[Residual]
    trials: int
    falls: int
    final_falls: int
    seed: int


def calibrate(
    target: Cells,
    *,
    physics: PhysicsSpec,
    init: FallInit,
    fit: Sequence[str] = PARAMETER_NAMES,
    trials: int = 150,
    falls: int = 20,
    final_falls: int = 100,
    seed: int = 0,
    nthread: int = 0,
    on_trial: Callable[[int, float, float], None] | None = None,
) -> CalibrationResult:
    """Fit the parameters named in `fit` (the others keep the values `physics` and `init` give) so that
    free falls reproduce `target`; `physics.hz` is the physics rate they are simulated at.

    `on_trial(number, value, best)` is called after every trial (progress).
    """
    import optuna

    unknown = [n for n in fit if n not in PARAMETER_NAMES]
    if unknown or not fit:
        raise UserError(
            f"cannot fit {', '.join(unknown) or 'nothing'}; the parameters are {', '.join(PARAMETER_NAMES)}"
        )
    configurations = sorted({arms for arms, _ in target}, key=ARM_CONFIGURATIONS.index)
    start = params_of(physics, init)
    ranges = {p.name: _range(p, physics) for p in PARAMETERS}

    def evaluate(trial: optuna.Trial) -> float:
        params = dict(start)
        for name in fit:
            low, high, log = ranges[name]
            params[name] = trial.suggest_float(name, low, high, log=log)
        p, i = spec_sections(params, physics, init)
        cells, _ = measure(p, i, falls, seed, configurations, nthread)
        return objective(cells, target)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=min(10, max(1, trials // 3)))
    study = optuna.create_study(direction="minimize", sampler=sampler)
    study.enqueue_trial({n: min(max(start[n], ranges[n][0]), ranges[n][1]) for n in fit})
    callbacks = [] if on_trial is None else [lambda s, t: on_trial(t.number, float(t.value), float(s.best_value))]
    study.optimize(evaluate, n_trials=trials, callbacks=callbacks)

    best = dict(start, **study.best_params)
    best_physics, best_init = spec_sections(best, physics, init)
    cells, _ = measure(best_physics, best_init, final_falls, seed, configurations, nthread)
    residuals = [Residual(arms, m, target[(arms, m)], cells[(arms, m)]) for arms, m in target]
    return CalibrationResult(
        best,
        best_physics,
        best_init,
        objective(cells, target),
        float(study.best_value),
        residuals,
        trials,
        falls,
        final_falls,
        seed,
    )


def _range(p: Parameter, physics: PhysicsSpec) -> tuple[float, float, bool]:
    """A parameter's search range; the time constant stays >= 2 timesteps (MuJoCo's clamp)."""
    low = max(p.low, 2.0 / physics.hz) if p.name == "contact_timeconst" else p.low
    return low, p.high, p.log


def targets_met(residuals: Sequence[Residual], tolerance: float = 0.15) -> dict[str, bool]:
    """The issue's targets: mean and p95 within `tolerance` of the thesis in every configuration, and
    left_bent's mean above right_bent's, as in the thesis (4.92 vs 3.79 kN)."""
    by = {(r.configuration, r.metric): r for r in residuals}
    close = all(abs(r.relative_error) <= tolerance for r in residuals if r.metric in ("mean_max_fz", "p95_max_fz"))
    left, right = by.get(("left_bent", "mean_max_fz")), by.get(("right_bent", "mean_max_fz"))
    sign = left is not None and right is not None and (left.ours - right.ours) * (left.target - right.target) > 0
    return {"mean_p95_within": close, "left_right_sign": sign}


def calibration_record(
    result: CalibrationResult, *, name: str, target: str, settings: dict[str, Any]
) -> CalibrationRecord:
    """The fit as the database stores it: parameters, objective, every cell's residual, the settings
    it ran with (`settings`: fit, trials, falls, final_falls, hz, seed) and the code's versions."""
    return CalibrationRecord(
        name=name,
        target=target,
        objective=result.objective,
        params=result.params,
        residuals=[
            {"configuration": r.configuration, "metric": r.metric, "target": r.target, "ours": r.ours}
            for r in result.residuals
        ],
        settings={
            **settings,
            "optimiser": "optuna TPESampler(multivariate)",
            "search_objective": result.search_objective,
        },
        versions=versions(),
        created_at=now(),
    )


def calibration_text(result: CalibrationResult, *, name: str, target: str, settings: dict[str, Any]) -> str:
    """The calibration file (`humanoid/calibration_file.py`'s format) of the fit, with a header saying
    how it was made."""
    s = settings
    header = [
        f"Written by `ballbot-lab calibrate --to {target}` ({s['trials']} trials, {s['falls']} falls per "
        "configuration,",
        f"{s['final_falls']} to measure the best; physics {s['hz']:g} Hz, seed {s['seed']}). The default specs read it",
        "(ballbot_lab/humanoid/calibration_file.py); docs/model.md explains the values.",
    ]
    physics = {
        "contact_timeconst": result.physics.contact_timeconst,
        "contact_dampratio": result.physics.contact_dampratio,
    }
    init = {k: getattr(result.init, k) for k in calibration_file.INIT_KEYS}
    return calibration_file.render(name, target, physics, init, header=header, extra={"objective": result.objective})
