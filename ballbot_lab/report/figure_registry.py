"""Which thesis figure a name means, and the one call that draws it from the database: the figure
counterpart of `tables.build_table`.

Names: "3.summary", "learning" (validation curves); Appendix A's A.1 ... A.8; chapter 4's
"silhouette", "clusters-kK", "ch4-learning" (learning curves) and Appendix B's B.1 ... B.5; chapter 5's 5.5 ... 5.19
and `balance-<paradigm>[-lqr]-<panel>`.
"""

from __future__ import annotations

from matplotlib.figure import Figure
from sqlalchemy.orm import Session

from ballbot_lab.core.errors import UserError, closest
from ballbot_lab.report.appendix_b import FIGURES as APPENDIX_B
from ballbot_lab.report.appendix_b import appendix_b_figure
from ballbot_lab.report.ch3_data import ch3_results_of_tables, ch3_traces
from ballbot_lab.report.ch3_figures import SUMMARY_FIGURE, SUMMARY_TABLES, ch3_summary_figure
from ballbot_lab.report.ch4_figures import ch4_figure
from ballbot_lab.report.ch4_learning import CH4_LEARNING_FIGURE, ch4_learning_curves, ch4_learning_figure
from ballbot_lab.report.ch5_figures import FIGURE_NAMES as CH5_FIGURES
from ballbot_lab.report.ch5_figures import ch5_figure, is_ch5_figure
from ballbot_lab.report.figures import FIGURE_IDS, appendix_a_figure, figure_train_test
from ballbot_lab.report.learning import LEARNING_FIGURE, learning_curves, learning_figure
from ballbot_lab.report.tables import CH3_SWEEP
from ballbot_lab.store.files import RunFiles

# The valid names as an error lists them ("clusters-kK": any stored clustering's K).
FIGURES = (
    *(SUMMARY_FIGURE, LEARNING_FIGURE, *FIGURE_IDS),
    *("silhouette", "clusters-kK", CH4_LEARNING_FIGURE, *APPENDIX_B, *CH5_FIGURES),
)
FIGURES_HELP = (
    f"{SUMMARY_FIGURE}, {LEARNING_FIGURE}, {', '.join(FIGURE_IDS)}, silhouette, clusters-kK, "
    f"{CH4_LEARNING_FIGURE}, B.1 ... B.5, "
    "5.5 ... 5.19, balance-<paradigm>[-lqr]-<tilt|motion|actions|tracking|reward>"
)


def _chapter4(name: str) -> bool:
    return name in ("silhouette", CH4_LEARNING_FIGURE) or name.startswith("clusters-k") or name in APPENDIX_B


def check_figure(name: str) -> None:
    """Raise the UserError naming the valid figures unless `name` is one of them."""
    if name not in (SUMMARY_FIGURE, LEARNING_FIGURE, *FIGURE_IDS) and not _chapter4(name) and not is_ch5_figure(name):
        raise UserError(f"unknown figure {name!r}; choose one of {', '.join(FIGURES)}{closest(name, FIGURES)}")


def build_figure(
    s: Session, name: str, *, sweep: str | None = None, physics: str | None = None, files: RunFiles | None = None
) -> tuple[Figure, list[str]]:
    """The figure `name` from the database behind `s`, and notes on what it was drawn from (which
    runs, what is missing). `physics`: for 3.summary and Appendix A, the physics id whose runs to
    draw (default: the most recently finished run's); the other figures ignore it. `files`: where
    the runs' files are, each checked before it is read (default: the run root beside the database)."""
    check_figure(name)
    if name == SUMMARY_FIGURE:
        results, notes = ch3_results_of_tables(s, SUMMARY_TABLES, sweep, physics=physics)
        return ch3_summary_figure(results), notes
    if name == LEARNING_FIGURE:
        curves = learning_curves(s, sweep)
        return learning_figure(curves, sweep), [f"{curves['run'].nunique()} runs with a validation curve"]
    if name == CH4_LEARNING_FIGURE:
        ch4_curves = ch4_learning_curves(s, sweep)
        return ch4_learning_figure(ch4_curves, sweep), [f"{ch4_curves['run'].nunique()} runs with a learning curve"]
    if is_ch5_figure(name):
        return ch5_figure(s, name, sweep, files), []
    if name in APPENDIX_B:
        return appendix_b_figure(s, name, sweep, files), []
    if _chapter4(name):
        return ch4_figure(s, name), []
    train, test = figure_train_test(name)
    traces, falls, notes = ch3_traces(s, train, test, sweep, physics=physics, files=files)
    if not traces:  # every panel would say "no run stored": refuse, as Appendix B does
        where = (f" in sweep {sweep!r}" if sweep else "") + (f" of physics {physics}" if physics else "")
        raise UserError(
            f"figure {name}: no evaluation traces stored for train {train}, test {test}{where}; "
            f"run `ballbot-lab sweep {CH3_SWEEP}`"
        )
    return appendix_a_figure(name, traces, falls), notes
