"""The few drawing steps the benchmark charts share, with Pillow (a dependency of rerun-sdk: the project has no
plotting library): a panel's frame, a series as a line with a dot at each point, a legend entry, the palette."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["GREY_AXIS", "GREY_FRAME", "PALETTE", "frame", "legend_entry", "series"]

# matplotlib's tab10, then black: the series' colours in order
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (0, 0, 0)]
GREY_FRAME = (160, 160, 160)  # a panel's outline
GREY_AXIS = (90, 90, 90)  # tick labels


def frame(draw, x0: float, y0: float, pw: float, ph: float) -> None:
    """A panel's outline: the pw × ph box whose top left corner is (x0, y0)."""
    draw.rectangle([x0, y0, x0 + pw, y0 + ph], outline=GREY_FRAME)


def series(draw, xy: Sequence[tuple[float, float]], colour) -> None:
    """The points joined by a line (when there are two or more), each with a dot."""
    if len(xy) > 1:
        draw.line(xy, fill=colour, width=2)
    for px, py in xy:
        draw.ellipse([px - 3, py - 3, px + 3, py + 3], fill=colour)


def legend_entry(draw, x: float, y: float, colour, label: str, *, text_dx: float = 36) -> None:
    """A short thick line from (x, y) and its label, `text_dx` to the right of x and centred on the line."""
    draw.line([x, y, x + 30, y], fill=colour, width=3)
    draw.text((x + text_dx, y - 6), label, fill="black")
