"""Strictly validated keyword settings of the cat-gym environments.

Unknown keys and bad values raise ``ValueError`` naming the valid keys or the
valid range, so a typo can never be silently ignored.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from cat_gym.presets import PRESETS
from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
from cat_gym.world.towns import TOWN_NAMES
from cat_gym.world.weather import WEATHER_NAMES, split_weather

TRAFFIC_LEVELS = ("empty", "regular", "dense")


@dataclass(frozen=True)
class EnvSettings:
    town: str | None = None
    """One of Town01..Town08; None: each reset draws a town from the seed."""
    route: int | None = None
    """Index of a training route of the town (deterministic per town); None: drawn from the seed."""
    traffic: str = "regular"
    """empty (no actors), regular (half the spawn points), dense (every spawn point)."""
    weather: str = "ClearNoon"
    """Weather x daylight name (cameras only)."""
    bev_channels: str = "full"
    """BEV preset: basic, history, forecast, full."""
    bev_size: int = 192
    """BEV height and width, pixels."""
    pixels_per_meter: float = 5.0
    camera_size: tuple[int, int] = (480, 270)
    """Camera image (width, height), pixels (student observations)."""
    camera_rig: dict | None = None
    """Overrides of the default rig: yaws_deg (left, front, right), fov_deg, x_m, y_m, z_m, pitch_deg."""
    preset: str | None = None
    """paper or cpu: sets camera_size, bev_size and pixels_per_meter unless given."""
    num_vehicles: int | None = None
    """Override the traffic level's number of background vehicles (more than a town has room for fill it, with a
    RuntimeWarning; ``info["num_vehicles"]`` tells how many were placed)."""
    num_pedestrians: int | None = None
    """Override the traffic level's number of pedestrians."""
    route_length_m: tuple[float, float] = (150.0, 400.0)
    """Length range of drawn training routes."""
    terminate_on_infraction: bool = False
    """End episodes on collisions and red lights too (RL training); the leaderboard rules do not."""
    desired_speed_mps: float = 6.0
    """Speed the shaped reward asks for (Roach: 6 m/s)."""
    gnss_noise_m: float = 0.5
    """Standard deviation of the GNSS position noise of the goal observation."""
    sudden_crossings: bool = True
    """Pedestrians sometimes step onto the road away from crosswalks."""

    def as_dict(self) -> dict:
        return asdict(self)


def _check(name: str, value, settings: dict) -> object:
    def bad(expected: str):
        raise ValueError(f"setting {name}={value!r} is invalid: expected {expected}")

    if name == "town":
        if value is not None and value not in TOWN_NAMES:
            bad(f"None or one of {', '.join(TOWN_NAMES)}")
    elif name == "route":
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            bad("None or an integer >= 0")
    elif name == "traffic":
        if value not in TRAFFIC_LEVELS:
            bad(f"one of {TRAFFIC_LEVELS}")
    elif name == "weather":
        if value not in WEATHER_NAMES:
            split_weather(str(value))  # raises with the list of names
    elif name == "bev_channels":
        if value not in BEV_CHANNEL_PRESETS:
            bad(f"one of {tuple(BEV_CHANNEL_PRESETS)}")
    elif name == "bev_size":
        if isinstance(value, bool) or not isinstance(value, int) or not 32 <= value <= 512:
            bad("an integer in [32, 512]")
    elif name == "pixels_per_meter":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 1.0 <= float(value) <= 20.0:
            bad("a number in [1, 20]")
        value = float(value)
    elif name == "camera_size":
        ok = isinstance(value, (tuple, list)) and len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and 16 <= v <= 2048 for v in value)
        if not ok:
            bad("(width, height), integers in [16, 2048]")
        value = (int(value[0]), int(value[1]))
    elif name == "camera_rig":
        from cat_gym.sensors.camera import check_rig

        value = None if value is None else check_rig(value)
    elif name == "preset":
        if value is not None and value not in PRESETS:
            bad(f"None or one of {tuple(PRESETS)}")
    elif name in ("num_vehicles", "num_pedestrians"):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 2000):
            bad("None or an integer in [0, 2000]")
    elif name == "route_length_m":
        ok = isinstance(value, (tuple, list)) and len(value) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                         and math.isfinite(v) for v in value)
        if not ok or not 20.0 <= value[0] <= value[1]:
            bad("(min, max) finite metres with 20 <= min <= max")
        value = (float(value[0]), float(value[1]))
    elif name in ("terminate_on_infraction", "sudden_crossings"):
        if not isinstance(value, bool):
            bad("True or False")
    elif name == "desired_speed_mps":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.5 <= float(value) <= 25.0:
            bad("a number in [0.5, 25]")
        value = float(value)
    elif name == "gnss_noise_m":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 10.0:
            bad("a number in [0, 10]")
        value = float(value)
    return value


def parse_settings(kwargs: dict, cls: type = EnvSettings) -> EnvSettings:
    """Validate keyword settings into an ``EnvSettings`` (or subclass ``cls``)."""
    valid = [f.name for f in fields(cls)]
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ValueError(f"unknown setting(s) {', '.join(unknown)}; valid settings: {', '.join(valid)}")
    values = {k: _check(k, v, kwargs) for k, v in kwargs.items()}
    preset = values.get("preset")
    if preset is not None:
        for key, value in PRESETS[preset].items():
            values.setdefault(key, value)
    return cls(**values)
