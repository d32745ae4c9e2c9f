"""How each weather x daylight looks to the cameras (DESIGN section 7).

A ``WeatherLook`` holds the light of a scene: sun direction and colour, ambient
(sky) light, sky gradient, haze colour and distance, wetness, rain and whether
cars drive with lights on. The numbers are hand-set to read plausibly; they change
only images, never the world or the BEV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cat_gym.world.weather import DAYLIGHTS, WEATHERS, WEATHER_NAMES, split_weather

# daylight: sun elevation (deg), sun azimuth (deg, counter-clockwise from world +x),
# sun colour, ambient colour, sky colour at the zenith and at the horizon (RGB 0-255)
_DAYLIGHT = {
    "Night": (-25.0, 0.0, (0.0, 0.0, 0.0), (0.09, 0.10, 0.15), (4, 6, 14), (16, 19, 32)),
    "Twilight": (-4.0, 200.0, (0.0, 0.0, 0.0), (0.30, 0.27, 0.36), (34, 40, 86), (176, 112, 102)),
    "Dawn": (8.0, 10.0, (0.85, 0.62, 0.48), (0.42, 0.40, 0.47), (86, 116, 178), (238, 178, 146)),
    "Morning": (30.0, 60.0, (0.80, 0.76, 0.68), (0.52, 0.54, 0.60), (78, 138, 218), (188, 208, 234)),
    "Noon": (70.0, 120.0, (0.85, 0.84, 0.80), (0.56, 0.58, 0.63), (58, 128, 228), (178, 204, 240)),
    "Sunset": (5.0, 190.0, (0.95, 0.52, 0.28), (0.44, 0.37, 0.40), (70, 78, 148), (248, 148, 86)),
}
# weather: cloud cover, wetness, rain intensity, haze (visibility) distance in metres
_WEATHER = {
    "Clear": (0.0, 0.0, 0.0, 420.0),
    "Cloudy": (0.8, 0.0, 0.0, 260.0),
    "Wet": (0.1, 0.7, 0.0, 320.0),
    "WetCloudy": (0.8, 0.7, 0.0, 230.0),
    "SoftRain": (0.9, 0.85, 0.35, 140.0),
    "HardRain": (1.0, 1.0, 1.0, 70.0),
}
assert set(_DAYLIGHT) == set(DAYLIGHTS) and set(_WEATHER) == set(WEATHERS)


@dataclass(frozen=True)
class WeatherLook:
    name: str
    sun_dir_world: np.ndarray
    """(3,) unit vector towards the sun, world frame (x east, y north, z up)."""
    sun_rgb: np.ndarray
    """(3,) direct light reaching a surface facing the sun (0-1 per channel)."""
    ambient_rgb: np.ndarray
    """(3,) light from the sky on every surface."""
    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    haze_rgb: np.ndarray
    """(3,) colour things fade to with distance (0-255)."""
    haze_distance_m: float
    """Distance at which haze covers 63 % of a surface's colour."""
    wetness: float
    rain: float
    lights_on: bool
    """Headlights, tail lights and lit windows (night and twilight)."""


def weather_look(name: str) -> WeatherLook:
    """The look of a weather name such as ``"HardRainSunset"``; ValueError lists the names."""
    if name not in WEATHER_NAMES:
        split_weather(name)  # raises with the valid names
    weather, daylight = split_weather(name)
    elevation, azimuth, sun, ambient, zenith, horizon = _DAYLIGHT[daylight]
    cloud, wetness, rain, haze_m = _WEATHER[weather]
    el, az = math.radians(elevation), math.radians(azimuth)
    sun_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    sun_rgb = np.asarray(sun, np.float64) * (1.0 - 0.85 * cloud)
    brightness = float(np.mean(horizon)) / 255.0
    grey = np.full(3, 60.0 + 110.0 * brightness)
    ambient_rgb = np.asarray(ambient, np.float64) * (1.0 + 0.25 * cloud) * (1.0 - 0.2 * rain)
    sky_zenith = (1.0 - 0.85 * cloud) * np.asarray(zenith, np.float64) + 0.85 * cloud * grey * brightness ** 0.5
    sky_horizon = (1.0 - 0.8 * cloud) * np.asarray(horizon, np.float64) + 0.8 * cloud * grey
    sky_zenith *= 1.0 - 0.3 * rain
    sky_horizon *= 1.0 - 0.25 * rain
    lights_on = daylight in ("Night", "Twilight") or rain >= 1.0
    return WeatherLook(
        name=name,
        sun_dir_world=sun_dir,
        sun_rgb=sun_rgb if elevation > 0 else np.zeros(3),
        ambient_rgb=ambient_rgb,
        sky_zenith=sky_zenith,
        sky_horizon=sky_horizon,
        haze_rgb=sky_horizon.copy(),
        haze_distance_m=haze_m,
        wetness=wetness,
        rain=rain,
        lights_on=lights_on,
    )
