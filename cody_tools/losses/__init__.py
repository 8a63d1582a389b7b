"""Auxiliary objectives, one file each; they know tensors, not agents or environments.

Every module here that defines ``OBJECTIVE`` (an ``Objective``) is found by ``OBJECTIVES``:
adding an objective means adding its file and naming it in a method (``methods.METHODS``).
"""

from __future__ import annotations

import importlib
import pkgutil

from ..errors import UsageError
from .curl import CurlInfoNCE, curl_loss
from .infonce import bilinear_scores, info_nce
from .mvmi import MultiViewInfoNCE, mvmi_loss
from .objective import AuxInputs, Objective
from .pred import prediction_loss
from .tmi import TemporalInfoNCE, tmi_loss

# parameters are created in this order (the optimiser state of older snapshots depends on it)
_FIRST = ("tmi", "mvmi", "pred", "curl")


def _discover() -> dict[str, Objective]:
    found = {}
    for info in pkgutil.iter_modules(__path__):
        obj = getattr(importlib.import_module(f"{__name__}.{info.name}"), "OBJECTIVE", None)
        if isinstance(obj, Objective):
            found[obj.name] = obj
    order = [n for n in _FIRST if n in found] + sorted(set(found) - set(_FIRST))
    return {n: found[n] for n in order}


OBJECTIVES: dict[str, Objective] = _discover()


def get_objective(name: str) -> Objective:
    """An objective by name; UsageError naming the known ones otherwise."""
    if name not in OBJECTIVES:
        raise UsageError(f"unknown objective '{name}'; known objectives: {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name]


__all__ = [
    "OBJECTIVES", "AuxInputs", "CurlInfoNCE", "MultiViewInfoNCE", "Objective", "TemporalInfoNCE",
    "bilinear_scores", "curl_loss", "get_objective", "info_nce", "mvmi_loss", "prediction_loss",
    "tmi_loss",
]
