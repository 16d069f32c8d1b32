"""How agents are named and drawn: labels made from what a job says it is, colours per model.

A label is for people only: it is made from ``metrics.json``'s identity fields (``agent`` of a
navigation job, ``model`` and ``update_rule`` of an accuracy job) and never read back.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

PLANNERS = {"none": "Q(0)", "dyna_mg": "Dyna-MG"}
MODELS = {"simple": "Simple", "mixfs": "MixFS"}


def model_label(model: str | None, update_rule: str | None = None, sep: str = " ") -> str:
    """``Simple``, ``MixFS``, ``MixFS (autograd)`` (``sep=", "``: ``MixFS, autograd``)."""
    name = MODELS.get(str(model), str(model))
    if update_rule not in (None, "two_step"):
        name += f" ({update_rule})" if sep == " " else f"{sep}{update_rule}"
    return name


def label(identity: Mapping[str, Any]) -> str:
    """The display name of an agent (``Dyna-MG(MixFS) + reward sources``, ``Q(0)``) or, for an
    accuracy job's ``{"model", "update_rule"}``, of a model (``MixFS (autograd)``)."""
    if "planner" not in identity:
        return model_label(identity.get("model"), identity.get("update_rule"))
    planner = identity["planner"]
    if planner == "none" or identity.get("model") is None:
        return PLANNERS.get(planner, planner)
    name = (f"{PLANNERS.get(planner, planner)}"
            f"({model_label(identity['model'], identity.get('update_rule'), sep=', ')})")
    return name + (" + reward sources" if identity.get("reward_sources") else "")
