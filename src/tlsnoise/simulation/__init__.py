"""Simulation: exact noise generators and the digital twin of the panel experiment (docs/guide.md,
``simulate``)."""

from ..noise.generators import davies_harte, fgn, mixed_noise, powerlaw_noise
from .panel import ChannelNoise, PanelScenario, SimulatedScan, simulate_panel, write_simulation

__all__ = [
    "ChannelNoise",
    "PanelScenario",
    "SimulatedScan",
    "davies_harte",
    "fgn",
    "mixed_noise",
    "powerlaw_noise",
    "simulate_panel",
    "write_simulation",
]
