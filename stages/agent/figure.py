"""An agent run's figure, `curves.png`: drawn by the agent stage, and again by `stages.runs --curves`
for committed experiments."""

from __future__ import annotations

from pathlib import Path

from stages.plots import Figure, Series, line_panels


def curves_png(path: Path, rows: list[dict], title: str) -> Figure:
    """An agent run's figure (the agent stage's curves.png): steps per solved maze and max checkpoint
    crossed against timesteps."""
    columns = {"mean_steps_per_maze": "mean steps per solved maze", "max_checkpoint": "max checkpoint crossed"}
    panels = [
        (label, [Series([(r["timesteps"], r[col]) for r in rows if r[col] is not None])])
        for col, label in columns.items()
    ]
    return line_panels(path, title, panels, "timesteps", x_max=max((r["timesteps"] for r in rows), default=1))
