"""How agents are drawn, and what every figure and table shares.

An agent's label (``mixfs_torch.identity.label``) is for people only: it is made from
``metrics.json``'s identity fields (``agent`` of a navigation job, ``model`` and
``update_rule`` of an accuracy job) and never read back. Colours, line styles and the order of
the tables' rows come from the same fields: the model (with its update rule) fixes an agent's
colour in every figure, the planner and reward sources its line (Dyna-MG solid, Dyna-Random
dotted; reward sources dashed, dash-dotted with Dyna-Random).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from mixfs_torch.identity import label as _label

DPI = 150  # of every PNG the package writes


# --- colours, line styles and row order, from the identity fields ------------------------------

def model_key(identity: Mapping[str, Any]) -> tuple[str | None, str | None]:
    """``(model, update_rule)`` of an agent or a model, ``(None, None)`` for Q(0), which learns
    none. A rule that the label leaves unnamed (``two_step``, Alg. 2, or none) is ``None``."""
    if identity.get("planner") == "none":
        return None, None
    rule = identity.get("update_rule")
    return identity.get("model"), None if rule in (None, "two_step") else str(rule)


# the known models in the tables' order, each with its colour; a rule other than two-step right
# after its two-step twin
_KNOWN = {
    (None, None): "0.45",  # Q(0)
    ("simple", None): "tab:blue",
    ("mixfs", None): "tab:red",
    ("mixfs", "autograd"): "tab:purple",
    ("mixfs3", None): "tab:green",
    ("mixfs3", "autograd"): "tab:olive",
}
_ORDER = list(_KNOWN)
# the colours of models the project does not know: none of the known models' colours
_OTHER_COLOURS = ["tab:orange", "tab:brown", "tab:pink", "tab:cyan"]
# the known planners in the tables' order, each with its line (Q(0)'s "none" plans nothing)
_PLANNER_LINES = {"none": "-", "dyna_mg": "-", "dyna_random": ":"}
_PLANNER_ORDER = list(_PLANNER_LINES)
# the line of an agent with reward sources, by its plain twin's line
_WITH_SOURCES = {"-": "--", ":": "-."}


def linestyle(identity: Mapping[str, Any]) -> str:
    """The line of an agent: Q(0) and Dyna-MG solid, Dyna-Random dotted (a planner the project
    does not know solid); reward sources dash it (``--``; ``-.`` on Dyna-Random's dots)."""
    line = _PLANNER_LINES.get(str(identity.get("planner")), "-")
    return _WITH_SOURCES[line] if identity.get("reward_sources") else line


def agent_style(identity: Mapping[str, Any], shade: int = 0, of: int = 1) -> dict[str, str]:
    """``{"color", "linestyle"}`` of an agent: the model and its update rule fix the colour,
    the planner and reward sources the line (``linestyle``). Where a figure holds ``of``
    settings of the same agent (a sweep over alpha), setting ``shade`` of them gets that colour
    from darker (0) to lighter."""
    key = model_key(identity)
    colour = _KNOWN.get(key)
    if colour is None:  # a model the project does not know: a stable colour from its name
        colour = _OTHER_COLOURS[sum(map(ord, f"{key[0]}/{key[1]}")) % len(_OTHER_COLOURS)]
    if of > 1:
        from matplotlib.colors import to_hex, to_rgb

        base = np.array(to_rgb(colour))
        t = np.linspace(-SHADE, SHADE, of)[shade]  # < 0: towards black, > 0: towards white
        colour = to_hex(base * (1 + t) if t < 0 else base + (1 - base) * t)
    return {"color": colour, "linestyle": linestyle(identity)}


SHADE = 0.5  # how far the darkest and the lightest setting of one agent move from its colour


def order(identity: Mapping[str, Any]) -> tuple:
    """Sort key of the tables' rows: Q(0), then by planner (Dyna-MG, Dyna-Random, then any
    other by name), then by model (Simple, MixFS, MixFS (autograd), MixFS3, MixFS3 (autograd),
    then any other by name); an agent with reward sources right after its plain twin. An
    accuracy job's model has no planner: by model alone."""
    planner = identity.get("planner", "none")
    planner_rank = (_PLANNER_ORDER.index(planner) if planner in _PLANNER_ORDER
                    else len(_PLANNER_ORDER))
    key = model_key(identity)
    rank = _ORDER.index(key) if key in _ORDER else len(_ORDER)
    return (planner_rank, "" if planner in _PLANNER_ORDER else str(planner), rank,
            bool(identity.get("reward_sources")), _label(identity))


# --- numbers ------------------------------------------------------------------------------------

def mean_ci(values, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs and its percentile-bootstrap interval: ``[R, ...] -> 3 x [...]``."""
    from mixfs_torch.stats import bootstrap_ci

    values = np.asarray(values, dtype=np.float64)
    lo, hi = bootstrap_ci(values, level=level)
    return values.mean(axis=0), np.asarray(lo), np.asarray(hi)


def mean_interval(mean: float, lo: float, hi: float, fmt: str = "{:.4f}") -> str:
    """``mean [lo, hi]``, the way the tables write a mean and its interval."""
    return f"{fmt.format(mean)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def value_format(values) -> str:
    """Four decimals, or scientific notation where a nonzero number is below 1e-3 in size."""
    nonzero = np.abs(np.asarray(values, dtype=np.float64))
    nonzero = nonzero[nonzero > 0]
    return "{:.4f}" if nonzero.size == 0 or nonzero.min() >= 1e-3 else "{:.3e}"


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

BAND_TITLE = "mean over runs, 95% bootstrap band"  # the legend title of every band


def use_agg() -> None:
    """Render to files only, whatever backend the environment asks for."""
    import matplotlib

    matplotlib.use("Agg", force=True)


def band(ax, x, values, style: Mapping[str, Any], label: str, lw: float = 1.5):
    """Draw the mean over runs of ``values [R, T]`` against ``x [T]`` and its 95%
    percentile-bootstrap band (``mixfs_torch.stats.bootstrap_ci``); returns the mean's line."""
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
