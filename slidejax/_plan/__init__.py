"""Planning one goal: the `Plan` schema, the initial guess, `plan`, certified landings and
implicit gradients.

`Plan` (`_schema`) costs equinox only; `plan` and `initial_guess` load the planner (diffrax,
optimistix) on first use (PEP 562), so that the command line reads plans without it.
"""

import importlib as _importlib
from typing import TYPE_CHECKING

from ._schema import Plan

if TYPE_CHECKING:
    from ._planner import initial_guess as initial_guess
    from ._planner import plan as plan

__all__ = ["Plan", "initial_guess", "plan"]


def __getattr__(name):
    if name in ("initial_guess", "plan"):
        return getattr(_importlib.import_module(f"{__name__}._planner"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
