"""What a job's agent is: the code of each of its parts, and the display names made from that.

A low module (no torch, nothing of ``analysis/`` or ``experiments/``): the jobs write these
fields, the analysis reads them, and both name agents with ``label``.

**The code of a part.** For every part of a job built from a ``_target_`` (the model and the
planner), ``metrics.json``'s identity (a control job's ``agent``, an accuracy job's top level)
holds three flat keys per part beside ``planner``, ``model``, ``update_rule`` and
``reward_sources`` (``code_fields``):

- ``<part>_class``: the class's import path, ``f"{cls.__module__}.{cls.__qualname__}"``
  (``mixfs_torch.models.mixfs.MixFS``, ``my_models.ClipMixFS``); None where the agent has no
  such part (Q(0) has neither).
- ``<part>_source``: None for a class of the package, whose code the package's version and git
  state name (``provenance``); for a class outside it, the sha256 hex digest of the source
  files of every class in its MRO that lies outside the package (``source_digest``: the files
  sorted by path, each file's path and bytes hashed), so that an edit to the class, or to a
  base class of one's own, changes it. Classes of the standard library and of the packages
  whose versions ``provenance`` records (torch's ``nn.Module``, ``object``) are named by those
  versions and left out. A class whose code has no file (made in an interactive session) is
  left out too, and said once in the log; where none has one, the source is None.
- ``<part>_file``: None for a class of the package; else the file that defines the class.

A ``metrics.json`` written before these keys existed lacks them: its classes are unknown
(None), and ``label`` names its parts as the package's.

**The label** (``label``) is for people only, never read back. A part whose class is the
package's own is named by its registered name (``Dyna-MG(MixFS)``, ``Q(0)``); a class from
outside the package by its ``__name__`` (``Dyna-MG(ClipMixFS)``, ``MyPlanner(MixFS)``), or, with
``qualified=True``, by its import path (``Dyna-MG(my_models.ClipMixFS)``), which the analysis
uses where two different classes would otherwise get equal labels.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import logging
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

#: the distributions whose versions a job records (``provenance``), by the name pip knows them
#: by: their classes are named by those versions, not by a digest of their source
PACKAGES = ("torch", "numpy", "hydra-core", "gymnasium", "tensorboard")

log = logging.getLogger(__name__)

PACKAGE = __name__.split(".")[0]  # mixfs_torch
#: the parts of a job built from a ``_target_``, in the order the identity lists them
PARTS = ("planner", "model")
#: the fields each part has (``<part>_<field>``)
FIELDS = ("class", "source", "file")

PLANNERS = {"none": "Q(0)", "dyna_mg": "Dyna-MG", "dyna_random": "Dyna-Random"}
MODELS = {"simple": "Simple", "mixfs": "MixFS", "mixfs3": "MixFS3"}


def class_path(cls: type) -> str:
    """``f"{cls.__module__}.{cls.__qualname__}"``: ``mixfs_torch.models.mixfs.MixFS``."""
    return f"{cls.__module__}.{cls.__qualname__}"


def of_package(path: str | None) -> bool:
    """Whether a class path names a class of the package (None, an unknown class, counts as
    the package's: a ``metrics.json`` from before the classes were recorded)."""
    return path is None or path == PACKAGE or path.startswith(PACKAGE + ".")


def fields(part: str) -> tuple[str, ...]:
    """The identity's keys of ``part``'s code: ``model_class``, ``model_source``,
    ``model_file``."""
    return tuple(f"{part}_{name}" for name in FIELDS)


def no_code(part: str) -> dict[str, None]:
    """The fields of a part the agent does not have: ``{"model_class": None, ...}``."""
    return dict.fromkeys(fields(part))


def code_fields(part: str, cls: type) -> dict[str, str | None]:
    """``<part>_class``, ``<part>_source`` and ``<part>_file`` of ``cls`` (this module's
    docstring)."""
    source, file = (None, None) if of_package(cls.__module__) else _code(cls)
    return dict(zip(fields(part), (class_path(cls), source, file), strict=True))


def code(identity: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The same facts per part, as ``provenance``'s ``code`` entry holds them:
    ``{"planner": {"class", "source", "file"}, "model": {...}}``, for the parts the identity
    names (an accuracy job's has a model only)."""
    return {part: {name: identity.get(f"{part}_{name}") for name in FIELDS}
            for part in PARTS if f"{part}_class" in identity}


def short(digest: str | None) -> str:
    """A source digest as a message writes it: its first 12 hex digits (``none``: the
    package's own code)."""
    return "none" if digest is None else digest[:12]


# --- the source of a class outside the package ------------------------------------------------

@functools.cache  # the code a class was made from does not change while it lives
def _code(cls: type) -> tuple[str | None, str | None]:
    files = source_files(cls)
    own = _file(cls)
    return source_digest(files), None if own is None else str(own)


def source_files(cls: type) -> list[Path]:
    """The files (resolved, sorted by path) that define the classes of ``cls``'s MRO that lie
    outside the package, the standard library and the recorded packages."""
    found = set()
    for klass in cls.__mro__:
        if not _outside(klass.__module__):
            continue
        file = _file(klass)
        if file is None:
            log.warning("%s has no source file: its code is not part of the job's record",
                        class_path(klass))
            continue
        found.add(file)
    return sorted(found, key=str)


def source_digest(files: Iterable[Path]) -> str | None:
    """sha256 over ``files`` in the order of their paths: for each, its path (UTF-8), a NUL
    byte, the file's bytes and a NUL byte. None for no file."""
    files = sorted((Path(f) for f in files), key=str)
    if not files:
        return None
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file).encode() + b"\0" + file.read_bytes() + b"\0")
    return digest.hexdigest()


def _file(cls: type) -> Path | None:
    try:
        found = inspect.getsourcefile(cls)
    except (TypeError, OSError):  # a built-in class, or one whose module has no file
        return None
    return None if found is None or not Path(found).is_file() else Path(found).resolve()


def _outside(module: str) -> bool:
    top = module.split(".")[0]
    return not (top == PACKAGE or top in sys.stdlib_module_names or top == "builtins"
                or top in _recorded_modules())


@functools.cache
def _recorded_modules() -> frozenset[str]:
    """The top-level modules of the packages whose versions ``provenance`` records (torch,
    numpy, hydra, ...): their classes are named by those versions."""
    import importlib.metadata


    def norm(name: str) -> str:
        return re.sub(r"[-_.]+", "-", name).lower()

    recorded = {norm(p) for p in PACKAGES}
    return frozenset(module for module, dists in
                     importlib.metadata.packages_distributions().items()
                     if any(norm(d) in recorded for d in dists))


# --- display names ----------------------------------------------------------------------------

def _own_class(identity: Mapping[str, Any], part: str, qualified: bool) -> str | None:
    """The name of ``part``'s class where it is not the package's own: its ``__name__``, or
    its import path (``qualified``); None for the package's."""
    path = identity.get(f"{part}_class")
    if of_package(path):
        return None
    return path if qualified else path.rsplit(".", 1)[-1]


def model_label(model: str | None, update_rule: str | None = None, sep: str = " ",
                cls: str | None = None) -> str:
    """``Simple``, ``MixFS``, ``MixFS (autograd)`` (``sep=", "``: ``MixFS, autograd``);
    ``cls`` names a class of one's own in the model's place (``ClipMixFS (autograd)``)."""
    name = cls if cls is not None else MODELS.get(str(model), str(model))
    if update_rule not in (None, "two_step"):
        name += f" ({update_rule})" if sep == " " else f"{sep}{update_rule}"
    return name


def label(identity: Mapping[str, Any], qualified: bool = False) -> str:
    """The display name of an agent (``Dyna-MG(MixFS) + reward sources``, ``Q(0)``,
    ``Dyna-MG(ClipMixFS)``) or, for an accuracy job's ``{"model", "update_rule", ...}``, of a
    model (``MixFS (autograd)``). A class from outside the package is named by its
    ``__name__``, or with ``qualified`` by its import path (``Dyna-MG(my_models.ClipMixFS)``)."""
    model_cls = _own_class(identity, "model", qualified)
    if "planner" not in identity:
        return model_label(identity.get("model"), identity.get("update_rule"), cls=model_cls)
    planner = identity["planner"]
    planner_name = _own_class(identity, "planner", qualified) or PLANNERS.get(planner, planner)
    if planner == "none" or identity.get("model") is None:
        return planner_name
    name = (f"{planner_name}"
            f"({model_label(identity['model'], identity.get('update_rule'), ', ', model_cls)})")
    return name + (" + reward sources" if identity.get("reward_sources") else "")
