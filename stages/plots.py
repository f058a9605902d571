"""The project's figures, drawn with matplotlib (Agg, no pyplot state) and saved byte-identically on a
rerun: matplotlib's default style whatever the user's matplotlibrc, and no version or date in the PNG.
Each function saves its figure and returns it (tests read its axes)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import matplotlib.style
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from stages.atomic import atomic_path

#: matplotlib's own ten colours, in its order (the first four named for the figures that pick them).
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf")  # fmt: skip
BLUE, ORANGE, GREEN, RED = PALETTE[:4]
#: matplotlib's tab20, for figures of more lines than PALETTE has colours (each pair: dark, then light).
PALETTE_20 = ("#1f77b4", "#aec7e8", "#ff7f0e", "#ffbb78", "#2ca02c", "#98df8a", "#d62728", "#ff9896", "#9467bd",
              "#c5b0d5", "#8c564b", "#c49c94", "#e377c2", "#f7b6d2", "#7f7f7f", "#c7c7c7", "#bcbd22", "#dbdb8d",
              "#17becf", "#9edae5")  # fmt: skip
#: More lines than this in every panel, the same in each: one legend beside the panels, not one on each.
SHARED_LEGEND_LINES = 4
WIDTH = 8.0  # inches at 100 dpi: 800 px, a README's column
METADATA = {"Software": None}  # PNG text chunks: none (matplotlib would write its version)


@dataclass
class Series:
    """One line: (x, y) points; `band`, optional (x, low, high) points shaded around it (e.g. the range
    over seeds); `label`, its name in the panel's legend; `dashed` for a reference, not a measurement."""

    points: list[tuple[float, float]]
    color: str = BLUE
    band: list[tuple[float, float, float]] = field(default_factory=list)
    label: str = ""
    dashed: bool = False


class Reference(NamedTuple):
    """A horizontal dashed line at `y`: a value to compare against (e.g. the paper's)."""

    y: float
    label: str
    color: str = "#555555"


class Panel(NamedTuple):
    """One axes of a stacked figure: its y label, its lines, and optional reference lines."""

    y_label: str
    lines: list[Series]
    references: tuple[Reference, ...] = ()


def new_figure(height: float, width: float = WIDTH) -> Figure:
    """A figure in matplotlib's default style (a user's matplotlibrc changes nothing we write)."""
    with matplotlib.style.context("default"):
        return Figure(figsize=(width, height), dpi=100, layout="constrained")


def save(fig: Figure, path: Path) -> None:
    """The figure as PNG at `path`, written atomically."""
    with matplotlib.style.context("default"), atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata=METADATA)


def palette(n: int) -> tuple[str, ...]:
    """`n` colours, one a line: PALETTE's, or PALETTE_20's when there are more lines than PALETTE has
    (repeating past 20)."""
    base = PALETTE if n <= len(PALETTE) else PALETTE_20
    return tuple(base[i % len(base)] for i in range(n))


def line_panels(
    path: Path, title: str, panels: list[Panel | tuple], x_label: str, x_max: float | None = None,
    log_x: bool = False,
) -> Figure:  # fmt: skip
    """Panels stacked over one shared x axis (from 0, or log-scaled, to `x_max` or the largest x), one
    per `Panel` (or (y_label, lines) pair), each with its own y scale from 0."""
    panels = [Panel(*p) for p in panels]
    names = [[s.label for s in p.lines if s.label] for p in panels]
    widest = max(range(len(panels)), key=lambda i: len(names[i]))
    shared = (
        not any(p.references for p in panels)
        and len(names[widest]) > SHARED_LEGEND_LINES
        and all(set(n) <= set(names[widest]) for n in names)
    )  # many lines, the same in each panel (or some of them): a legend on each would hide them
    height = 0.6 + 2.4 * len(panels)
    columns = -(-len(names[widest]) // int((height - 0.6) * 5)) if shared else 0  # ~5 small-font rows an inch
    with matplotlib.style.context("default"):
        fig = new_figure(height, WIDTH + 3.2 * columns)
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        fig.suptitle(title)
        for ax, panel in zip(axes, panels):
            for s in panel.lines:
                if len(s.band) > 1:
                    x, lo, hi = np.asarray(s.band, dtype=float).T
                    ax.fill_between(x, lo, hi, color=s.color, alpha=0.2, linewidth=0)
                if s.points:
                    x, y = np.asarray(s.points, dtype=float).T
                    ax.plot(x, y, color=s.color, label=s.label or None, linestyle="--" if s.dashed else "-",
                            marker="o" if len(x) == 1 else None)  # fmt: skip
            for ref in panel.references:
                ax.axhline(ref.y, color=ref.color, linestyle="--", linewidth=1, label=ref.label)
            ax.set_ylabel(panel.y_label)
            ax.set_ylim(bottom=0)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelbottom=True)  # each panel's x values readable on it
            if not shared and (any(s.label for s in panel.lines) or panel.references):
                ax.legend(fontsize="small", loc="best")
        if shared:
            fig.legend(*axes[widest].get_legend_handles_labels(), loc="outside right center", fontsize="small",
                       ncols=columns)  # fmt: skip
        if log_x:
            axes[-1].set_xscale("log")
        else:
            axes[-1].set_xlim(0, x_max)
        if x_max is not None and log_x:
            axes[-1].set_xlim(right=x_max)
        for ax in axes:
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 1.5M, not 1.5 and a "1e6" in the corner
        axes[-1].set_xlabel(x_label)
        save(fig, path)
    return fig


def matrix_png(path: Path, matrix: np.ndarray, labels: list[str], title: str, x_label: str, y_label: str) -> Figure:
    """A count matrix shaded by row share, each cell printed as share and count (a confusion matrix)."""
    share = matrix / np.maximum(matrix.sum(1, keepdims=True), 1)
    with matplotlib.style.context("default"):
        fig = new_figure(5.2, 6.4)
        ax = fig.subplots()
        image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        k = len(labels)
        for i in range(k):
            for j in range(k):
                ink = "white" if share[i, j] > 0.5 else "black"
                ax.text(j, i, f"{share[i, j]:.1%}\n{matrix[i, j]:,}", ha="center", va="center", color=ink,
                        fontsize="small")  # fmt: skip
        ax.set_xticks(range(k), labels)
        ax.set_yticks(range(k), labels)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(title)
        fig.colorbar(image, ax=ax, label="share of the row")
        save(fig, path)
    return fig


def image_rows(path: Path, title: str, rows: list[tuple[str, list[np.ndarray]]], cells: int) -> Figure:
    """Rows of RGB pictures of `cells`×`cells` grids (e.g. frames and their reconstructions), each row
    named on its first picture, cell coordinates on the axes."""
    n = max(len(images) for _, images in rows)
    with matplotlib.style.context("default"):
        fig = new_figure(0.5 + 1.4 * len(rows), max(1.4 * n, 4.0))
        axes = fig.subplots(len(rows), n, squeeze=False)
        fig.suptitle(title)
        ticks = [0, cells // 2, cells]
        for r, (label, images) in enumerate(rows):
            for c in range(n):
                ax = axes[r, c]
                if c >= len(images):
                    ax.set_axis_off()
                    continue
                ax.imshow(images[c], extent=(0, cells, cells, 0), interpolation="nearest")
                ax.set_xticks(ticks)
                ax.set_yticks(ticks)
                ax.tick_params(labelsize="x-small")
                if c == 0:
                    ax.set_ylabel(label)
        fig.supxlabel("cell column (rows: cell row)", fontsize="small")
        save(fig, path)
    return fig


def trajectories_png(
    path: Path, title: str, paths: list[np.ndarray], x_label: str, y_label: str, colour_label: str
) -> Figure:
    """2-D paths (float[n_i, 2] each): a grey line per path, its points coloured by their position along
    it (0 at the start, 1 at the end) with a colour bar."""
    with matplotlib.style.context("default"):
        fig = new_figure(6.0, 7.2)
        ax = fig.subplots()
        points = None
        for xy in paths:
            ax.plot(xy[:, 0], xy[:, 1], color="#a0a0a0", linewidth=0.8, zorder=1)
            t = np.linspace(0, 1, len(xy)) if len(xy) > 1 else np.zeros(1)
            points = ax.scatter(xy[:, 0], xy[:, 1], c=t, cmap="coolwarm", vmin=0, vmax=1, s=14, zorder=2)
        if points is not None:
            fig.colorbar(points, ax=ax, label=colour_label)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        save(fig, path)
    return fig
