"""The job's value pictures, drawn with NumPy and Pillow: no matplotlib, no other process.

A picture (``images/value_function``, ``experiments.images``) shows one run's value panel
(``analysis.panels.ValuePanel``: ``max_a Q`` on a grid over the task's 2-D state and one greedy
path) as the README's value figures show it: the value map in viridis with its colour bar, the
maze's walls, goal and border (Mountain Car's goal line, a box's edge), the path with its start,
its marks (Mountain Car's pushes) and its end, the axes with their ticks, a legend, and a title
that says how the path ended.

``Frame(task)`` lays the picture out once, at its first panel: what never moves is drawn then
(the axes, their ticks and labels, the colour bar's gradient and label, the legend), and what
lies over the value map and never moves (the walls, the goal, the border) is kept as the few
pixels it covers, each with its colour and coverage. Each picture then draws only what a learner
changes, on a copy of that frame: the value map (each pixel the colour of the grid cell under
it, from viridis's 256 colours, as matplotlib's ``imshow`` with ``interpolation="nearest"``
colours it), the fixed pixels put back over it, the path and its marks (drawn at twice the size
and averaged down, so that their edges are smooth), the title and the colour bar's ticks: a few
milliseconds a picture.

Text is Pillow's own font (``ImageFont.load_default``, which needs Pillow 10.1 with FreeType:
``missing``), the same wherever the job runs; it has no minus sign or subscripts, so a minus is
a hyphen and a subscript is drawn smaller and lower.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixfs_torch.analysis.panels import ValuePanel, colour_range

#: matplotlib's viridis, its 256 colours rounded to bytes: the value map's colours, low to high
VIRIDIS = np.frombuffer(bytes.fromhex(
    "44015444025645045745055946075a46085c460a5d460b5e470d60470e614710634711644713654814674816"
    "6848176948186a481a6c481b6d481c6e481d6f481f7048207148217348237448247548257648267748287848"
    "2979472a7a472c7a472d7b472e7c472f7d46307e46327e46337f463480453581453781453882443983443a83"
    "443b84433d84433e85423f854240864241864142874144874045884046883f47883f48893e49893e4a893e4c"
    "8a3d4d8a3d4e8a3c4f8a3c508b3b518b3b528b3a538b3a548c39558c39568c38588c38598c375a8c375b8d36"
    "5c8d365d8d355e8d355f8d34608d34618d33628d33638d32648e32658e31668e31678e31688e30698e306a8e"
    "2f6b8e2f6c8e2e6d8e2e6e8e2e6f8e2d708e2d718e2c718e2c728e2c738e2b748e2b758e2a768e2a778e2a78"
    "8e29798e297a8e297b8e287c8e287d8e277e8e277f8e27808e26818e26828e26828e25838e25848e25858e24"
    "868e24878e23888e23898e238a8d228b8d228c8d228d8d218e8d218f8d21908d21918c20928c20928c20938c"
    "1f948c1f958b1f968b1f978b1f988b1f998a1f9a8a1e9b8a1e9c891e9d891f9e891f9f881fa0881fa1881fa1"
    "871fa28720a38620a48621a58521a68522a78522a88423a98324aa8325ab8225ac8226ad8127ad8128ae8029"
    "af7f2ab07f2cb17e2db27d2eb37c2fb47c31b57b32b67a34b67935b77937b87838b9773aba763bbb753dbc74"
    "3fbc7340bd7242be7144bf7046c06f48c16e4ac16d4cc26c4ec36b50c46a52c56954c56856c66758c7655ac8"
    "645cc8635ec96260ca6063cb5f65cb5e67cc5c69cd5b6ccd5a6ece5870cf5773d05675d05477d1537ad1517c"
    "d2507fd34e81d34d84d44b86d54989d5488bd6468ed64590d74393d74195d84098d83e9bd93c9dd93ba0da39"
    "a2da37a5db36a8db34aadc32addc30b0dd2fb2dd2db5de2bb8de29bade28bddf26c0df25c2df23c5e021c8e0"
    "20cae11fcde11dd0e11cd2e21bd5e21ad8e219dae319dde318dfe318e2e418e5e419e7e419eae51aece51bef"
    "e51cf1e51df4e61ef6e620f8e621fbe723fde725"
), dtype=np.uint8).reshape(256, 3)
#: a colour index past viridis's: a cell whose value is not finite, shown as the background
BAD = len(VIRIDIS)
COLOURS = np.concatenate([VIRIDIS, np.full((1, 3), 255, dtype=np.uint8)])

WHITE, BLACK = (255, 255, 255), (0, 0, 0)
GOLD = (255, 215, 0)  # the goal (matplotlib's "gold")
RED = (214, 39, 40)  # the path's end (matplotlib's "tab:red")
FRAME_GREY = (204, 204, 204)  # the legend's frame
GOAL_ALPHA = 0.6  # the maze's goal disc lets the value map show through
SCALE = 2  # lines and marks are drawn this many times larger and averaged down
PT = 100 / 72  # pixels per point: the sizes of the README's figures at 100 dpi


def missing() -> str | None:
    """Why this process cannot draw the pictures (Pillow, with FreeType, from 10.1 on), or None
    where it can."""
    try:
        from PIL import ImageFont, features
    except ImportError:
        return "Pillow: pip install 'pillow>=10.1'"
    if not features.check("freetype2"):
        return "Pillow with FreeType (its font): pip install 'pillow>=10.1'"
    try:
        ImageFont.load_default(size=10)
    except TypeError:  # before 10.1: no size, a bitmap font
        return "Pillow 10.1 or later (its scalable font): pip install 'pillow>=10.1'"
    return None


@functools.cache
def font(size: int):
    """Pillow's own font at ``size`` pixels."""
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


# --- colours and ticks -------------------------------------------------------------------------

def value_range(value: np.ndarray) -> tuple[float, float]:
    """The colour scale of a value map (``panels.colour_range``) over its finite values."""
    finite = value[np.isfinite(value)]
    return colour_range(finite) if finite.size else (-0.5, 0.5)


def colour_index(value: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """Each value's colour in ``COLOURS``, as matplotlib picks it from a 256-colour map:
    ``floor(256 (v - vmin) / (vmax - vmin))`` clipped to ``[0, 255]``; ``BAD`` where the value
    is not finite."""
    with np.errstate(invalid="ignore"):
        scaled = (np.asarray(value, dtype=np.float64) - vmin) * (len(VIRIDIS) / (vmax - vmin))
        index = np.clip(np.floor(scaled), 0, len(VIRIDIS) - 1)
    return np.where(np.isfinite(scaled), index, BAD).astype(np.intp)


def nice_ticks(lo: float, hi: float, most: int) -> list[float]:
    """At most ``most`` ticks in ``[lo, hi]``, a round step apart (1, 2, 2.5 or 5 times a power
    of ten, the smallest that gives no more), as matplotlib's default locator picks them."""
    if not hi > lo:
        return [lo]
    power = 10.0 ** math.floor(math.log10((hi - lo) / most))
    for m in (1, 2, 2.5, 5, 10, 20, 25, 50):
        step = m * power
        first, last = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
        if last - first + 1 <= most:
            return [k * step for k in range(first, last + 1)]
    return [lo, hi]


def tick_labels(ticks: Sequence[float]) -> list[str]:
    """The ticks' numbers, all with the fewest decimals that show each exactly (``-0.5``,
    ``0.0``, ``0.5``); in scientific notation where they are very small or very large."""
    if not ticks:
        return []
    step = min((abs(b - a) for a, b in zip(ticks, ticks[1:], strict=False)),
               default=abs(ticks[0]) or 1.0)
    largest = max(abs(t) for t in ticks)
    if step < 1e-4 or largest >= 1e5:
        return [f"{t:.3g}" for t in ticks]
    for decimals in range(10):
        if all(abs(round(t, decimals) - t) <= 1e-6 * step for t in ticks):
            break
    return [f"{round(t, decimals) + 0.0:.{decimals}f}" for t in ticks]


# --- drawing with Pillow -----------------------------------------------------------------------

class Layer:
    """Shapes over the box ``(left, top, width, height)`` of a picture, drawn ``SCALE`` times
    larger on a transparent image and averaged down (``down``): their edges come out smooth.
    Positions are the picture's (``(column, row)``, ``(0, 0)`` its top left corner), sizes in
    its pixels."""

    def __init__(self, left: int, top: int, width: int, height: int) -> None:
        from PIL import Image, ImageDraw

        self.left, self.top = left, top
        self.image = Image.new("RGBA", (width * SCALE, height * SCALE), (0, 0, 0, 0))
        self.draw = ImageDraw.Draw(self.image)

    def _xy(self, points) -> list[tuple[float, float]]:
        return [((c - self.left) * SCALE, (r - self.top) * SCALE) for c, r in points]

    def line(self, points, colour, width: float, round_ends: bool = True) -> None:
        """A polyline ``width`` wide, its joints round (and its ends, with ``round_ends``)."""
        xy = self._xy(points)
        w = max(1, round(width * SCALE))
        if len(xy) > 1:
            self.draw.line(xy, fill=colour, width=w)
        # Pillow's own round joints cost two pie slices a vertex in Python; a disc is one call
        for c, r in xy if round_ends else xy[1:-1]:
            self._circle(c, r, w / 2, colour)

    def _circle(self, c: float, r: float, radius: float, fill=None, outline=None,
                width: int = 0) -> None:
        self.draw.ellipse((c - radius, r - radius, c + radius, r + radius), fill=fill,
                          outline=outline, width=width)

    def disc(self, c: float, r: float, radius: float, fill, edge=None, edge_width: float = 0):
        """A disc of ``radius`` around ``(c, r)``, its edge (centred on the rim) in ``edge``."""
        (x, y), = self._xy([(c, r)])
        if edge is None or edge_width <= 0:
            self._circle(x, y, radius * SCALE, fill)
            return
        half = edge_width * SCALE / 2
        self._circle(x, y, radius * SCALE + half, edge)
        if fill is not None:
            self._circle(x, y, max(radius * SCALE - half, 0), fill)

    def ring(self, c: float, r: float, radius: float, colour, width: float) -> None:
        (x, y), = self._xy([(c, r)])
        half = width * SCALE / 2
        self._circle(x, y, radius * SCALE + half, outline=colour, width=max(1, round(2 * half)))

    def polygon(self, points, fill, edge=None, edge_width: float = 0) -> None:
        """A polygon filled with ``fill``, its edge ``edge_width`` wide around it."""
        self.draw.polygon(self._xy(points), fill=fill)
        if edge is not None and edge_width > 0:
            self.line([*points, points[0]], edge, edge_width)

    def box(self, corners, colour, width: float) -> None:
        """The outline of the box ``(c0, r0, c1, r1)``, ``width`` wide, centred on its edges."""
        c0, r0, c1, r1 = corners
        self.line([(c0, r0), (c1, r0), (c1, r1), (c0, r1), (c0, r0)], colour, width,
                  round_ends=False)

    def down(self):
        """What was drawn, at the picture's size: an RGBA image of the box."""
        return self.image.reduce(SCALE)


def marker(layer: Layer, kind: str, c: float, r: float) -> None:
    """One of the README's markers at ``(c, r)``: ``start`` (a white dot), ``end`` (a red X),
    ``dot`` (a point of the maze's path), ``<``, ``o``, ``>`` (Mountain Car's pushes)."""
    if kind == "start":
        layer.disc(c, r, 4 * PT, WHITE, BLACK, PT)
    elif kind == "end":
        size = 10 * PT  # matplotlib's filled X, ms = 10
        layer.polygon([(c + size * u, r - size * v) for u, v in X_SHAPE], RED, BLACK, PT)
    elif kind == "dot":
        layer.disc(c, r, 1.6 * PT, WHITE, BLACK, 0.9 * PT)
    elif kind == "o":
        layer.disc(c, r, 2.25 * PT, WHITE, BLACK, 0.7 * PT)
    elif kind in "<>":
        s = 2.75 * PT * (1 if kind == ">" else -1)
        layer.polygon([(c + s, r), (c - s, r - abs(s)), (c - s, r + abs(s))], WHITE, BLACK,
                      0.7 * PT)
    else:
        raise ValueError(f"no marker {kind!r}")


#: matplotlib's filled X marker (``"X"``), on a unit square
X_SHAPE = ((-0.25, -0.5), (0, -0.25), (0.25, -0.5), (0.5, -0.25), (0.25, 0), (0.5, 0.25),
           (0.25, 0.5), (0, 0.25), (-0.25, 0.5), (-0.5, 0.25), (-0.25, 0), (-0.5, -0.25))


def label_mask(parts: Sequence[tuple[str, bool]], size: int):
    """A line of text as a mask (Pillow ``"L"`` image): ``(text, subscript)`` parts, a
    subscript smaller and lower."""
    from PIL import Image, ImageDraw

    main, small = font(size), font(max(6, round(0.72 * size)))
    ascent, descent = main.getmetrics()
    drop = round(0.25 * size)
    widths = [(small if sub else main).getlength(text) for text, sub in parts]
    mask = Image.new("L", (math.ceil(sum(widths)) + 2, ascent + descent + drop), 0)
    draw, x = ImageDraw.Draw(mask), 0.0
    for (text, sub), width in zip(parts, widths, strict=True):
        draw.text((x, ascent + (drop if sub else 0)), text, font=small if sub else main,
                  fill=255, anchor="ls")
        x += width
    return mask


def put_label(image, parts: Sequence[tuple[str, bool]], size: int, centre: tuple[float, float],
              upright: bool = False) -> None:
    """Text (``label_mask``) in black on ``image``, centred on ``centre``; ``upright``: turned
    a quarter anticlockwise, read from bottom to top."""
    from PIL import Image, ImageDraw

    mask = label_mask(parts, size)
    if upright:
        mask = mask.transpose(Image.Transpose.ROTATE_90)
    at = (round(centre[0] - mask.width / 2), round(centre[1] - mask.height / 2))
    ImageDraw.Draw(image).bitmap(at, mask, fill=BLACK)


def fit_text(draw, xy: tuple[float, float], text: str, size: int, width: int,
             anchor: str = "mt") -> None:
    """``text`` at ``xy`` in black at ``size`` pixels, smaller where it is wider than
    ``width``."""
    while size > 7 and font(size).getlength(text) > width:
        size -= 1
    draw.text(xy, text, font=font(size), fill=BLACK, anchor=anchor)


# --- the frame ---------------------------------------------------------------------------------

VALUE_LABEL = (("max", False), ("a", True), (" Q(x, a)", False))


@dataclass(frozen=True)
class Layout:
    """Where a picture's parts are, in pixels (``(left, top, width, height)`` boxes): the axes'
    inside (``axes``, over the data box ``xlim`` x ``ylim``), the value map's data box
    (``extent``), the colour bar, and the legend's first row."""

    width: int
    height: int
    axes: tuple[int, int, int, int]
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    extent: tuple[float, float, float, float]  # x0, x1, y0, y1
    bar: tuple[int, int, int, int]
    legend_top: int
    legend_columns: int
    ticks: int  # at most this many ticks on an axis (8 on a box's)


def maze_layout(task: dict[str, Any]) -> Layout:
    """The maze's picture: 460 x 400, the square area with a margin of 6 % (a path that leaves
    it ends one sub-step outside), the legend in one row below."""
    b = float(task.get("bound", 1.0))
    margin = 0.06 * b
    return Layout(460, 400, (52, 40, 290, 290), (-b - margin, b + margin),
                  (-b - margin, b + margin), (-b, b, -b, b), (356, 69, 14, 232), 371, 4, 6)


def box_layout(task: dict[str, Any]) -> Layout:
    """A 2-D box's picture: 560 x 440, the box with a margin of 3 % (a trajectory may end on its
    edge), the legend in rows of three below."""
    low, high = (np.asarray(task[k], dtype=np.float64) for k in ("low", "high"))
    margin = 0.03 * (high - low)
    return Layout(560, 440, (64, 40, 390, 290), (low[0] - margin[0], high[0] + margin[0]),
                  (low[1] - margin[1], high[1] + margin[1]),
                  (low[0], high[0], low[1], high[1]), (466, 54, 14, 261), 371, 3, 8)


class Frame:
    """One task's value pictures (``task``: its ``settings()``), one after another.

    ``draw(panel, title)`` gives the picture of a ``ValuePanel`` as ``[H, W, 3]`` of ``np.uint8``
    (RGB), titled ``title`` and how its path ended. The first lays the frame out (``Layout``:
    ``maze_layout`` or ``box_layout``); the later ones redraw only what changes. A panel whose
    fixed parts differ (a box task's start, which the legend names, or its goal line) lays the
    frame out again. ``pixel`` says where a state lies in the picture.

    ``bar_label`` names the colour bar (``(text, subscript)`` parts; the value's by default). A
    panel without a path (``states`` None: a map alone, the model-error picture's) gets no
    path, no path entries in the legend, and ``how`` as its second title line.
    """

    def __init__(self, task: dict[str, Any],
                 bar_label: Sequence[tuple[str, bool]] | None = None) -> None:
        self.task = dict(task)
        self.bar_label = tuple(VALUE_LABEL if bar_label is None else bar_label)
        self.maze = self.task.get("env") == "maze2d"
        self.layout = maze_layout(self.task) if self.maze else box_layout(self.task)
        self._base = None  # the frame, a Pillow RGB image
        self._fixed: tuple | None = None  # what the frame was laid out for
        self._cells: dict[tuple[int, int], tuple] = {}  # grid shape: where each cell shows

    def pixel(self, x, y) -> tuple[Any, Any]:
        """Where the state ``(x, y)`` (numbers or arrays) lies in the picture: ``(column,
        row)``, ``(0, 0)`` the picture's top left corner; the pixel ``[floor(row),
        floor(column)]`` holds it."""
        lay = self.layout
        left, top, w, h = lay.axes
        (x0, x1), (y0, y1) = lay.xlim, lay.ylim
        return (left + (np.asarray(x) - x0) / (x1 - x0) * w,
                top + (y1 - np.asarray(y)) / (y1 - y0) * h)

    # the picture ------------------------------------------------------------------------------

    def draw(self, panel: ValuePanel, title: str) -> np.ndarray:
        from PIL import Image, ImageDraw

        fixed = self._fixed_parts(panel)
        if self._base is None or fixed != self._fixed:
            self._lay_out(panel, fixed)
        lay = self.layout
        left, top, w, h = lay.axes
        vmin, vmax = value_range(panel.value)
        image = self._base.copy()
        image.paste(Image.fromarray(self._map(panel.value, vmin, vmax)), (left, top))
        marks = None if panel.states is None else self._marks(panel)
        if marks is not None:
            down = marks.down()
            image.paste(down, (marks.left, marks.top), down)
        draw = ImageDraw.Draw(image)
        way = "greedy path" if self.maze else "greedy trajectory"
        centre = left + w / 2
        how = panel.how if panel.states is None else f"{way}: {panel.how}"
        for text, y in ((title, 5), (how, 20)):
            fit_text(draw, (self._centred(text, centre, 11), y), text, 11, lay.width - 8)
        self._bar_ticks(draw, vmin, vmax)
        return np.asarray(image)

    def _centred(self, text: str, centre: float, size: int) -> float:
        # centred over the axes where it fits, else moved in to fit the picture
        half = min(font(size).getlength(text), self.layout.width - 8) / 2
        return min(max(centre, 4 + half), self.layout.width - 4 - half)

    def _map(self, value: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
        """The axes' inside: the value map's colours, the fixed pixels over them."""
        rows, cols, flat = self._cells_of(value.shape)
        region = self._inside.copy()
        index = colour_index(value, vmin, vmax).ravel()
        region[rows, cols] = COLOURS[index[flat]]
        where, keep, add = self._over
        out = region.reshape(-1, 3)
        out[where] = np.rint(out[where] * keep + add).astype(np.uint8)
        return region

    def _cells_of(self, shape: tuple[int, int]) -> tuple:
        """The axes' rows and columns (slices) that the value map covers, and the grid cell
        each of their pixels shows (flat indices), for a map of ``shape``."""
        if shape not in self._cells:
            lay = self.layout
            _, _, w, h = lay.axes
            x0, x1, y0, y1 = lay.extent
            centres_x = lay.xlim[0] + (np.arange(w) + 0.5) / w * (lay.xlim[1] - lay.xlim[0])
            centres_y = lay.ylim[1] - (np.arange(h) + 0.5) / h * (lay.ylim[1] - lay.ylim[0])
            rows = np.flatnonzero((centres_y >= y0) & (centres_y <= y1))
            cols = np.flatnonzero((centres_x >= x0) & (centres_x <= x1))
            # row i of the map is at the i-th x2 from below (imshow's origin="lower")
            i = np.minimum(((centres_y[rows] - y0) / (y1 - y0) * shape[0]).astype(np.intp),
                           shape[0] - 1)
            j = np.minimum(((centres_x[cols] - x0) / (x1 - x0) * shape[1]).astype(np.intp),
                           shape[1] - 1)
            self._cells[shape] = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1),
                                  i[:, None] * shape[1] + j[None, :])
        return self._cells[shape]

    def _marks(self, panel: ValuePanel) -> Layer | None:
        """The path, its marks, its start and its end, on a layer over the part of the axes
        they cover (None where they cover none of it)."""
        x = np.asarray(panel.states, dtype=np.float64)
        cols, rows = self.pixel(x[:, 0], x[:, 1])
        left, top, w, h = self.layout.axes
        pad = 12
        c0, c1 = max(int(np.floor(cols.min())) - pad, left), min(int(cols.max()) + pad, left + w)
        r0, r1 = max(int(np.floor(rows.min())) - pad, top), min(int(rows.max()) + pad, top + h)
        if c0 >= c1 or r0 >= r1:
            return None
        layer = Layer(c0, r0, c1 - c0, r1 - r0)
        points = list(zip(cols.tolist(), rows.tolist(), strict=True))
        core = (1.8 if self.maze else 1.6) * PT
        layer.line(points, BLACK, core + 1.4 * PT)  # matplotlib's stroke of 3.2 pt around it
        layer.line(points, WHITE, core)
        if self.maze:
            for c, r in points:
                marker(layer, "dot", c, r)
            start = self.pixel(*self.task["start"])
        else:
            start = points[0]
            if panel.goal_line is not None:  # Mountain Car: each decision shaped as its push
                for (c, r), a in zip(points[:-1], np.asarray(panel.actions).tolist(),
                                     strict=True):
                    marker(layer, "<o>"[a] if 0 <= a < 3 else "o", c, r)
        marker(layer, "start", *start)
        marker(layer, "end", *points[-1])
        return layer

    def _bar_ticks(self, draw, vmin: float, vmax: float) -> None:
        bl, bt, bw, bh = self.layout.bar
        ticks = nice_ticks(vmin, vmax, 6)
        for t, text in zip(ticks, tick_labels(ticks), strict=True):
            r = bt + (vmax - t) / (vmax - vmin) * bh
            row = min(int(r), bt + bh - 1)
            draw.line((bl + bw, row, bl + bw + 3, row), fill=BLACK)
            draw.text((bl + bw + 6, r), text, font=font(10), fill=BLACK, anchor="lm")

    # the frame --------------------------------------------------------------------------------

    def _fixed_parts(self, panel: ValuePanel) -> tuple:
        """What of a panel the frame shows: a box task's start (the legend names it) and
        goal line."""
        if self.maze:
            return (panel.states is None,)
        start = None if panel.states is None else tuple(map(float, np.asarray(panel.states)[0]))
        return start, panel.goal_line

    def _lay_out(self, panel: ValuePanel, fixed: tuple) -> None:
        from PIL import Image, ImageDraw

        lay = self.layout
        base = Image.new("RGB", (lay.width, lay.height), WHITE)
        draw = ImageDraw.Draw(base)
        left, top, w, h = lay.axes
        draw.rectangle((left - 1, top - 1, left + w, top + h), outline=BLACK)  # the spines
        # the axes' ticks, their numbers and the axes' names
        xticks = nice_ticks(*lay.xlim, lay.ticks)
        for t, text in zip(xticks, tick_labels(xticks), strict=True):
            c = int(self.pixel(t, 0.0)[0])
            draw.line((c, top + h, c, top + h + 4), fill=BLACK)
            draw.text((c + 0.5, top + h + 6), text, font=font(10), fill=BLACK, anchor="mt")
        yticks = nice_ticks(*lay.ylim, lay.ticks)
        for t, text in zip(yticks, tick_labels(yticks), strict=True):
            r = int(self.pixel(0.0, t)[1])
            draw.line((left - 5, r, left - 1, r), fill=BLACK)
            draw.text((left - 7, r + 0.5), text, font=font(10), fill=BLACK, anchor="rm")
        mountain_car = not self.maze and fixed[1] is not None
        names = ((("position", False),), (("velocity", False),)) if mountain_car else \
            ((("x", False), ("1", True)), (("x", False), ("2", True)))
        put_label(base, names[0], 12, (left + w / 2, top + h + 27))
        put_label(base, names[1], 12, (10, top + h / 2), upright=True)
        # the colour bar: viridis from the bottom up, its frame, its name
        bl, bt, bw, bh = lay.bar
        shares = (bh - np.arange(bh) - 0.5) / bh
        gradient = VIRIDIS[np.minimum((shares * len(VIRIDIS)).astype(np.intp), 255)]
        base.paste(Image.fromarray(np.ascontiguousarray(
            np.broadcast_to(gradient[:, None], (bh, bw, 3)))), (bl, bt))
        draw.rectangle((bl - 1, bt - 1, bl + bw, bt + bh), outline=BLACK)
        put_label(base, self.bar_label, 11, (bl + bw + 56, bt + bh / 2), upright=True)
        self._legend(base, fixed)
        self._base = base
        self._fixed = fixed
        self._inside = np.full((h, w, 3), 255, dtype=np.uint8)
        self._over = self._overlay(panel)

    def _overlay(self, panel: ValuePanel) -> tuple:
        """What lies over the value map and never moves, as the pixels of the axes it covers
        (flat indices), the share of the map each keeps and the colour each adds."""
        lay = self.layout
        left, top, w, h = lay.axes
        under, over = Layer(left, top, w, h), Layer(left, top, w, h)
        x0, x1, y0, y1 = lay.extent
        if self.maze:
            task = self.task
            gc, gr = self.pixel(*task["goal"])
            radius = task["goal_radius"] / (lay.xlim[1] - lay.xlim[0]) * w
            under.disc(gc, gr, radius, (*GOLD, round(255 * GOAL_ALPHA)))
            over.ring(gc, gr, radius, BLACK, 1.2 * PT)
            for a1, b1, a2, b2 in task["walls"]:
                over.line([self.pixel(a1, b1), self.pixel(a2, b2)], BLACK, 4 * PT)
        elif panel.goal_line is not None:  # Mountain Car's goal, across the whole axes
            c = float(self.pixel(panel.goal_line, 0.0)[0])
            ends = [(c, top - 2), (c, top + h + 2)]
            over.line(ends, BLACK, 3.2 * PT, round_ends=False)
            over.line(ends, GOLD, 2.2 * PT, round_ends=False)
        (c0, c1), (r1, r0) = self.pixel(np.array([x0, x1]), np.array([y0, y1]))
        over.box((float(c0), float(r0), float(c1), float(r1)), BLACK, 1.5 * PT)
        from PIL import Image

        both = np.asarray(Image.alpha_composite(under.image, over.image).reduce(SCALE))
        alpha = both[..., 3].reshape(-1)
        where = np.flatnonzero(alpha)
        share = alpha[where, None].astype(np.float32) / 255
        colour = both[..., :3].reshape(-1, 3)[where].astype(np.float32)
        return where, 1 - share, colour * share

    def _legend(self, base, fixed: tuple) -> None:
        """The legend's entries in rows below the axes, each its mark and its words, framed."""
        from PIL import ImageDraw

        lay = self.layout
        if self.maze:
            entries = [("goal", "goal")]
            if not fixed[0]:  # a panel with its path
                entries += [("path", "greedy path"), ("start", "start"),
                            ("end", "end of the path")]
        else:
            start, goal_line = fixed
            entries = [] if start is None else [("trajectory", "greedy trajectory")]
            if goal_line is not None:
                entries = [("goal line", f"goal: position {goal_line:g}"), *entries]
                if start is not None:
                    entries += [("<", "push left"), ("o", "no push"), (">", "push right")]
            if start is not None:
                entries += [("start", "start ({:.3g}, {:.3g})".format(*start)),
                            ("end", "end of the trajectory")]
        if not entries:
            return
        size, icon, gap, row_height = 10, 24, 14, 17
        ncols = lay.legend_columns
        rows = [entries[i:i + ncols] for i in range(0, len(entries), ncols)]
        widths = [max(icon + 5 + font(size).getlength(row[k][1]) for row in rows if k < len(row))
                  for k in range(min(ncols, len(entries)))]  # each column as wide as its widest
        total = sum(widths) + gap * (len(widths) - 1)
        x0 = round((lay.width - total) / 2)
        y0 = lay.legend_top
        height = row_height * len(rows) + 6
        draw = ImageDraw.Draw(base)
        draw.rectangle((x0 - 6, y0, x0 + total + 6, y0 + height), outline=FRAME_GREY)
        layer = Layer(x0 - 6, y0, round(total) + 13, height + 1)
        for n, row in enumerate(rows):
            r = y0 + 3 + row_height * n + row_height / 2
            x = x0
            for k, (kind, words) in enumerate(row):
                self._legend_mark(layer, kind, x, x + icon, r)
                draw.text((x + icon + 5, r), words, font=font(size), fill=BLACK, anchor="lm")
                x += widths[k] + gap
        down = layer.down()
        base.paste(down, (layer.left, layer.top), down)

    @staticmethod
    def _legend_mark(layer: Layer, kind: str, c0: float, c1: float, r: float) -> None:
        mid = (c0 + c1) / 2
        if kind == "goal":  # the disc as it shows over white
            shown = tuple(round(GOAL_ALPHA * g + (1 - GOAL_ALPHA) * 255) for g in GOLD)
            layer.disc(mid, r, 5.5, shown, BLACK, 1.2 * PT)
        elif kind in ("path", "trajectory"):
            core = (1.8 if kind == "path" else 1.6) * PT
            layer.line([(c0 + 2, r), (c1 - 2, r)], BLACK, core + 1.4 * PT)
            layer.line([(c0 + 2, r), (c1 - 2, r)], WHITE, core)
            if kind == "path":
                marker(layer, "dot", mid, r)
        elif kind == "goal line":
            layer.line([(c0 + 2, r), (c1 - 2, r)], BLACK, 3.2 * PT, round_ends=False)
            layer.line([(c0 + 2, r), (c1 - 2, r)], GOLD, 2.2 * PT, round_ends=False)
        else:
            marker(layer, kind, mid, r)
