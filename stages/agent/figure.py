"""An agent run's figure, `curves.png`: drawn by the agent stage, and again by `stages.runs --curves`
for committed experiments."""

from __future__ import annotations

from pathlib import Path

from stages.plots import Figure, Series, line_panels


def curves_png(path: Path, rows: list[dict], title: str) -> Figure:
    """An agent run's figure (the agent stage's curves.png): steps per solved maze, max checkpoint crossed
    and, where the rows have them (runs since they were logged), the policy's entropy and the value loss,
    against timesteps."""
    columns = {"mean_steps_per_maze": "mean steps per solved maze", "max_checkpoint": "max checkpoint crossed",
               "entropy": "policy entropy (nats)", "value_loss": "value loss"}  # fmt: skip
    panels = []
    for col, label in columns.items():
        points = [(r["timesteps"], r[col]) for r in rows if r.get(col) is not None]
        if points or col in ("mean_steps_per_maze", "max_checkpoint"):
            panels.append((label, [Series(points)]))
    return line_panels(path, title, panels, "timesteps", x_max=max((r["timesteps"] for r in rows), default=1))
