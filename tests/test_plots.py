"""The figure functions: readable axes (ticks and labels on both), the same bytes on a rerun."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from stages.plots import (
    BLUE,
    ORANGE,
    PALETTE,
    SHARED_LEGEND_LINES,
    Panel,
    Reference,
    Series,
    image_rows,
    line_panels,
    matrix_png,
    palette,
    trajectories_png,
)


def readable(ax) -> bool:
    """Both axes of `ax` carry tick labels with text, and the axes a label or the figure a title."""
    ax.figure.canvas.draw()  # tick labels get their text when drawn
    ticks = [[t.get_text() for t in f() if t.get_text()] for f in (ax.get_xticklabels, ax.get_yticklabels)]
    return all(ticks)


def draw_all(tmp_path):
    """Every figure function once, as the stages call them: {name: figure}."""
    lines = [Series([(0, 1), (50, 3), (100, 2)], BLUE, [(0, 0.5, 1.5), (100, 1.5, 2.5)], "tdc"),
             Series([(0, 0), (100, 1)], ORANGE, label="vae")]  # fmt: skip
    return {
        "line_panels": line_panels(
            tmp_path / "lines.png",
            "Figure 11: 16x16",
            [Panel("max checkpoint", lines, (Reference(80, "paper"),)), ("solved", [Series([(0, 0), (100, 4)])])],
            "timesteps",
        ),
        "log_x": line_panels(
            tmp_path / "log.png", "log", [("y", [Series([(1, 1), (10, 2), (100, 3)])])], "x", log_x=True
        ),
        "matrix_png": matrix_png(
            tmp_path / "m.png", np.array([[5, 1], [2, 7]]), ["0", "1"], "confusion", "pred", "true"
        ),
        "image_rows": image_rows(
            tmp_path / "img.png",
            "frames",
            [("frame", [np.zeros((16, 16, 3), np.uint8)] * 3), ("decoded", [np.full((16, 16, 3), 200, np.uint8)] * 2)],
            cells=2,
        ),
        "trajectories_png": trajectories_png(
            tmp_path / "t.png",
            "PCA",
            [np.random.default_rng(0).normal(size=(9, 2)), np.ones((1, 2))],
            "PC 1",
            "PC 2",
            "time within the maze",
        ),
    }


def test_every_figure_has_ticks_and_labels_on_both_axes(tmp_path):
    for name, fig in draw_all(tmp_path).items():
        plotted = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.axison]
        assert plotted, name
        for ax in plotted:
            assert readable(ax), f"{name}: an axis without tick labels"
        labelled = [ax for ax in plotted if ax.get_xlabel() or ax.get_ylabel()]
        assert labelled or fig.get_suptitle(), name
        assert fig.get_suptitle() or any(ax.get_title() for ax in plotted), f"{name}: no title"
    # The line figure: legend entries, the reference line, the band, and y from 0.
    ax = draw_all(tmp_path)["line_panels"].axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["tdc", "vae", "paper"]
    assert ax.get_ylim()[0] == 0 and len(ax.collections) == 1


def test_the_same_figure_is_the_same_bytes_in_another_process(tmp_path):
    draw_all(tmp_path / "a")
    code = "import sys; from pathlib import Path; sys.path.insert(0, '.'); import tests.test_plots as t; "
    code += "t.draw_all(Path(sys.argv[1]))"
    (tmp_path / "b").mkdir()
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], check=True)
    for png in sorted((tmp_path / "a").iterdir()):
        data = png.read_bytes()
        assert data == (tmp_path / "b" / png.name).read_bytes(), png.name
        assert b"Software" not in data and b"matplotlib" not in data.lower()


@pytest.fixture(autouse=True)
def _folders(tmp_path):
    (tmp_path / "a").mkdir()


def test_many_lines_the_same_in_every_panel_share_one_legend_beside_the_panels(tmp_path):
    n = SHARED_LEGEND_LINES + 8  # more variants than PALETTE has colours
    colours = palette(n)
    assert len(set(colours[:n])) == n and palette(len(PALETTE)) == PALETTE
    lines = [Series([(0, i), (10, i + 1)], colours[i], label=f"variant {i}") for i in range(n)]
    fig = line_panels(tmp_path / "many.png", "many", [("a", lines[1:]), ("b", lines)], "timesteps")
    assert [ax.get_legend() for ax in fig.axes] == [None, None]
    assert [t.get_text() for t in fig.legends[0].get_texts()] == [s.label for s in lines]
    few = line_panels(tmp_path / "few.png", "few", [("a", lines[:2]), ("b", lines[:1])], "timesteps")
    assert not few.legends and all(ax.get_legend() for ax in few.axes)
