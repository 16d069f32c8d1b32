"""How agents are drawn, and what every figure and table shares: colours, line styles and the
tables' row order come from an agent's identity fields, never from its label (for people only).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from mixfs_torch.identity import PARTS, of_package
from mixfs_torch.identity import label as _label

DPI = 150  # of every PNG the package writes
BAND_TITLE = "mean over runs, 95% bootstrap band"  # the legend title of every band
SHADE = 0.5  # how far the darkest and the lightest setting of one agent move from its colour

# the package's models in the tables' order, each with its colour; a rule other than two-step
# right after its two-step twin
_KNOWN = {(None, None): "0.45", ("simple", None): "tab:blue", ("mixfs", None): "tab:red",
          ("mixfs", "autograd"): "tab:purple", ("mixfs3", None): "tab:green",
          ("mixfs3", "autograd"): "tab:olive"}
_ORDER = list(_KNOWN)
# the colours of a model the package does not know, or of a class of one's own: none is a known
# model's colour
_OTHER_COLOURS = ["tab:orange", "tab:brown", "tab:pink", "tab:cyan", "navy", "magenta",
                  "goldenrod", "teal"]
_PLANNER_LINES = {"none": "-", "dyna_mg": "-", "dyna_random": ":"}  # in the tables' order
_WITH_SOURCES = {"-": "--", ":": "-."}  # an agent with reward sources, by its plain twin's line


def model_key(identity: Mapping[str, Any]) -> tuple[str | None, str | None]:
    """``(model, update_rule)`` of an agent or a model, ``(None, None)`` for Q(0); two-step
    (Alg. 2), the rule the label leaves unnamed, is ``None``."""
    if identity.get("planner") == "none":
        return None, None
    rule = identity.get("update_rule")
    return identity.get("model"), None if rule in (None, "two_step") else str(rule)


def own_code(identity: Mapping[str, Any]) -> str:
    """The import paths and source digests of the agent's classes from outside the package
    (``my_models.ClipMixFS@<sha256>``), ``""`` where every class is the package's."""
    return ";".join(f"{identity[f'{p}_class']}@{identity.get(f'{p}_source')}" for p in PARTS
                    if not of_package(identity.get(f"{p}_class")))


def agent_style(identity: Mapping[str, Any], shade: int = 0, of: int = 1) -> dict[str, str]:
    """``{"color", "linestyle"}`` of an agent: the model (and its rule) fixes the colour; the
    planner the line (Dyna-MG solid, Dyna-Random dotted), reward sources dash it. A model the
    package does not know, or an agent with a class of one's own (``own_code``: a subclass of
    MixFS too), gets an ``_OTHER_COLOURS`` from its name or code, the same every time. Setting
    ``shade`` of ``of`` settings of one agent (a sweep over alpha) gets a darker or lighter one."""
    key, own = model_key(identity), own_code(identity)
    colour = None if own else _KNOWN.get(key)
    if colour is None:
        name = own or f"{key[0]}/{key[1]}"
        colour = _OTHER_COLOURS[zlib.crc32(name.encode()) % len(_OTHER_COLOURS)]
    if of > 1:
        from matplotlib.colors import to_hex, to_rgb

        base = np.array(to_rgb(colour))
        t = np.linspace(-SHADE, SHADE, of)[shade]  # < 0: towards black, > 0: towards white
        colour = to_hex(base * (1 + t) if t < 0 else base + (1 - base) * t)
    line = _PLANNER_LINES.get(str(identity.get("planner")), "-")  # an unknown planner: solid
    return {"color": colour,
            "linestyle": _WITH_SOURCES[line] if identity.get("reward_sources") else line}


def looks(curves: list[dict]) -> list[dict[str, str]]:
    """The looks of one figure's curves (``Setting.look``), where two would look alike (two
    classes of one's own whose colours meet) the later one taking the first other colour that
    sets it apart: no two curves of a figure look the same."""
    found: list[dict[str, str]] = []
    for c in curves:
        look = dict(c["agent"].look)
        look["color"] = next(colour for colour in [look["color"], *_OTHER_COLOURS] if all(
            (colour, look["linestyle"]) != (o["color"], o["linestyle"]) for o in found))
        found.append(look)
    return found


def order(identity: Mapping[str, Any]) -> tuple:
    """Sort key of the tables' rows: Q(0), then by planner (Dyna-MG, Dyna-Random, any other by
    name), then by model (``_KNOWN``'s order, any other by name), reward sources after their
    plain twin; an accuracy job's model by model alone."""
    planner = identity.get("planner", "none")
    planners = list(_PLANNER_LINES)
    known = planner in planners
    key = model_key(identity)
    return (planners.index(planner) if known else len(planners), "" if known else str(planner),
            _ORDER.index(key) if key in _ORDER else len(_ORDER),
            bool(identity.get("reward_sources")), _label(identity))


def markdown_table(header: list[str], rows: list[list[str]], right: set[int] = frozenset()) -> str:
    """A Markdown table; columns whose index is in ``right`` are right-aligned."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]

    def line(cells):
        return "| " + " | ".join(str(c).rjust(w) if i in right else str(c).ljust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))) + " |"
    rule = "| " + " | ".join("-" * (w - 1) + ":" if i in right else "-" * w
                             for i, w in enumerate(widths)) + " |"
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


# --- drawing ------------------------------------------------------------------------------------

def use_agg() -> None:
    """Render to files only, whatever backend the environment asks for."""
    import matplotlib

    matplotlib.use("Agg", force=True)


def band(ax, x, values, style: Mapping[str, Any], label: str, lw: float = 1.5):
    """The mean over runs of ``values [R, T]`` against ``x [T]`` and its 95% bootstrap band
    (``summaries.mean_ci``); returns the mean's line."""
    from mixfs_torch.analysis.summaries import mean_ci

    mean, lo, hi = mean_ci(values)
    (line,) = ax.plot(x, mean, lw=lw, label=label, **style)
    ax.fill_between(x, lo, hi, color=style["color"], alpha=0.2, lw=0)
    return line


def plain_log_ticks(axis) -> None:
    """Tick labels of a log axis as plain numbers (0.05, 100); on a range of at most 1.5 decades
    the minor ticks at 2, 3 and 5 times a power of ten are labelled too."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def minor(v, _):
        mantissa = v / 10 ** np.floor(np.log10(v) + 1e-9)
        return f"{v:g}" if round(mantissa) in (2, 3, 5) else ""

    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    lo, hi = axis.get_view_interval()
    short = lo > 0 and np.log10(hi / lo) <= 1.5
    axis.set_minor_formatter(FuncFormatter(minor) if short else NullFormatter())
