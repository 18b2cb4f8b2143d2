"""config/companion.toml: every tunable of the companion, one section per concept.

Each section's dataclass lives with the module it tunes; this module only gathers them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion import config
from companion.config import spec
from companion.control.feedback_linearization import ControlSettings
from companion.guidance.colregs import ColregsSettings
from companion.guidance.supervisor import GuidanceSettings
from companion.guided_turn import GuidedTurnSettings
from companion.link.settings import LinkSettings
from companion.tracking import TrackingSettings

DEFAULT_PATH = config.CONFIG_DIR / "companion.toml"


@dataclass(frozen=True, slots=True, kw_only=True)
class CompanionSettings:
    vessel_model: str = spec("cybership2", doc="config/vessels/<name>.toml")
    guidance: GuidanceSettings = spec(GuidanceSettings())
    control: ControlSettings = spec(ControlSettings())
    colregs: ColregsSettings = spec(ColregsSettings())
    tracking: TrackingSettings = spec(TrackingSettings())
    link: LinkSettings = spec(LinkSettings())
    guided_turn: GuidedTurnSettings = spec(GuidedTurnSettings())


def load_settings(path: str | Path = DEFAULT_PATH) -> CompanionSettings:
    """Load and validate config/companion.toml (or another file of the same schema)."""
    return config.load(CompanionSettings, path)
