"""Shared by the pilot's bit-for-bit tests (test_pilot_direct, test_pilot_fused): the pilot's parameters for the
shipped settings, and a float array's bits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from companion.pilot import PilotParams
from companion.settings import load_settings
from companion.vessel import load_vessel


def pilot_params(colregs: dict | None = None, **guidance) -> PilotParams:
    """PilotParams of config/companion.toml with ``[guidance]`` keys (and ``colregs``: ``[colregs]`` keys)
    overridden, Cybership II, disc 3.5 m, hull 2 m."""
    s = load_settings()
    s = replace(s, guidance=replace(s.guidance, **guidance), colregs=replace(s.colregs, **(colregs or {})))
    return PilotParams.build(s, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)


def bits(x) -> list[int]:
    """The float64 bit patterns of x (a number sequence or array), to compare to the bit."""
    return np.asarray(x, dtype=np.float64).view(np.int64).tolist()
