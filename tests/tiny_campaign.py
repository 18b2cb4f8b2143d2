"""The tiny two-ship scenario of the campaign tests (tests/unit/tools/test_campaign.py and the cluster test)."""

from __future__ import annotations


def tiny(name: str, target_north_m: float = 10.0, duration_s: float = 60.0) -> str:
    """Own ship runs north to its target; a slow drifter passes 9 m abeam, inside the 10.5 m COLREGs band
    (d_CR + hysteresis of config/companion.toml, of disc separation: 9 m - 1 m - 1 m = 7 m), so every run has exactly one encounter."""
    return f"""name = "{name}"
duration_s = {duration_s}
[[vessel]]
name = "own"
position_m = [0.0, 0.0]
heading_deg = 0.0
target_m = [{target_north_m}, 0.0]
disc_radius_m = 1.0
hull_radius_m = 0.5
[[vessel]]
name = "drifter"
controlled = false
position_m = [12.0, 9.0]
heading_deg = 180.0
speed_mps = 0.05
disc_radius_m = 1.0
hull_radius_m = 0.5
"""
