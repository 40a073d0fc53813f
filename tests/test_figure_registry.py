"""report/figure_registry: a figure name routes to its chapter, an unknown one is refused with the choices."""

from __future__ import annotations

import pytest
from matplotlib.figure import Figure

from ballbot_lab.core.errors import UserError
from ballbot_lab.report.figure_registry import FIGURES, build_figure, check_figure
from ballbot_lab.store import open_store


@pytest.mark.parametrize(
    "name", ["3.summary", "A.1", "silhouette", "clusters-k12", "B.3", "5.15", "balance-planar-tilt"]
)
def test_every_kind_of_figure_name_is_accepted(name):
    check_figure(name)


def test_an_unknown_figure_names_the_choices():
    with pytest.raises(UserError) as err:
        check_figure("A.9")
    assert "unknown figure 'A.9'" in str(err.value)
    assert ", ".join(FIGURES) in str(err.value)


def test_an_appendix_a_figure_of_an_empty_database_says_what_to_run(tmp_path):
    with open_store(str(tmp_path / "r.sqlite")) as store, store.session() as s:
        fig, notes = build_figure(s, "A.1")
    assert isinstance(fig, Figure)
    assert notes[-1] == "no evaluation traces stored for along -> along; run `ballbot-lab sweep sweeps/ch3-quick.toml`"
