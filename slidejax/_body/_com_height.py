"""The centre of mass's height above the table: checked here, used by the load transfer
(`_friction._load_transfer`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from .._friction._load_transfer import TILTING


def at_height(body: Any, com_height, always: bool = False) -> Any:
    """`body` with its COM `com_height` above the table; load transfer on unless the height
    is the number 0 (and not `always`)."""
    concrete = not isinstance(com_height, jax.core.Tracer)
    if concrete:
        try:
            h = float(com_height)
        except (TypeError, ValueError):
            raise ValueError(
                f"com_height must be a number in m (the COM's height above the table), got {com_height!r}"
            ) from None
        if not (np.isfinite(h) and h >= 0):
            raise ValueError(f"com_height must be finite and >= 0 (m above the table), got {com_height!r}")
        if h == 0 and not always:
            return body
    if not isinstance(body.friction, TILTING):
        raise ValueError(
            "com_height needs a friction strategy that integrates a tilted pressure (CentredRule, the "
            f"default, GaussQuadrature or PointSupports), not {type(body.friction).__name__}; drop "
            "com_height or change friction"
        )
    return dataclasses.replace(
        body, com_height=jnp.asarray(com_height, dtype=body.mass.dtype), load_transfer=True
    )
