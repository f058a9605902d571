"""Small line plots as PNG (PIL only: the project draws a few curves, no plotting library needed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stages.atomic import atomic_path

BLUE, ORANGE, GREEN, RED = (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)


@dataclass
class Series:
    """One line: (x, y) points; `band`, optional (x, low, high) points shaded around it; `label`, its
    name in the panel's legend (none drawn when no line of a panel has one)."""

    points: list[tuple[float, float]]
    color: tuple[int, int, int] = BLUE
    band: list[tuple[float, float, float]] = field(default_factory=list)
    label: str = ""


def line_panels(
    path: Path, title: str, panels: list[tuple[str, list[Series]]], x_label: str, x_max: float | None = None
) -> None:
    """Panels stacked, one per (label, series); each scaled to its own maximum (y from 0, x from 0 to
    `x_max`, by default the largest x)."""
    from PIL import Image, ImageDraw, ImageFont

    w, h, pad = 640, 220, 44
    img = Image.new("RGB", (w, len(panels) * h + 24), "white")
    draw, font = ImageDraw.Draw(img), ImageFont.load_default()
    draw.text((8, 4), title, fill="black", font=font)
    top_x = x_max or max((x for _, lines in panels for s in lines for x, _ in s.points), default=1)
    for k, (label, lines) in enumerate(panels):
        y0 = 24 + k * h
        ys = [v for s in lines for _, v in s.points] + [hi for s in lines for _, _, hi in s.band]
        top_y = max(ys, default=1) or 1
        box = (pad, y0 + 16, w - 12, y0 + h - 24)
        draw.rectangle(box, outline="black")
        draw.text((pad, y0 + 2), f"{label} (max {top_y:g})", fill="black", font=font)
        draw.text((w - 120, y0 + h - 20), f"{x_label} (to {top_x:,})", fill="black", font=font)

        def at(x, v, box=box, top_y=top_y):
            return box[0] + (box[2] - box[0]) * x / top_x, box[3] - (box[3] - box[1]) * v / top_y

        for s in lines:
            if len(s.band) > 1:
                light = tuple(int(c + (255 - c) * 0.75) for c in s.color)
                outline = [at(x, hi) for x, _, hi in s.band] + [at(x, lo) for x, lo, _ in reversed(s.band)]
                draw.polygon(outline, fill=light)
            xy = [at(x, v) for x, v in s.points]
            if len(xy) > 1:
                draw.line(xy, fill=s.color, width=2)
        for j, s in enumerate(s for s in lines if s.label):  # the legend, on the label's row
            x = w - 12 - 130 * (len([s for s in lines if s.label]) - j)
            draw.line([(x, y0 + 8), (x + 16, y0 + 8)], fill=s.color, width=3)
            draw.text((x + 20, y0 + 2), s.label, fill="black", font=font)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
