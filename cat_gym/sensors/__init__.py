"""Sensors: observations rendered from a town and a snapshot history.

``BevRenderer`` is loaded on first use, so that reading the BEV's layout (``bev_layout``)
or colours does not compile the renderer's kernels."""

from cat_gym.sensors.bev_layout import BEV_CHANNEL_NAMES, BEV_CHANNEL_PRESETS
from cat_gym.sensors.colorize import colorize_bev

__all__ = ["BEV_CHANNEL_NAMES", "BEV_CHANNEL_PRESETS", "BevRenderer", "colorize_bev"]


def __getattr__(name: str):
    if name == "BevRenderer":
        from cat_gym.sensors.bev import BevRenderer

        return BevRenderer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
