"""``CatUrban-Student-v0`` (three RGB cameras) and ``CatUrban-Both-v0`` (cameras and BEV)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from cat_gym.envs.teacher import CatUrbanTeacherEnv
from cat_gym.envs.urban import CatUrbanEnv
from cat_gym.sensors.camera import CAMERA_NAMES


class CatUrbanStudentEnv(CatUrbanEnv):
    """
    ## Description
    The same drive as ``CatUrban-Teacher-v0`` (town, traffic, route, scoring,
    reward, episode end), seen the way CaT's student sees it: three RGB cameras on
    the ego, no privileged state. The images show the road with its lane marks,
    crosswalks, sidewalks, kerbs and buildings; vehicles, bicycles and pedestrians
    as shaded solid shapes; traffic lights with their lamps lit; sky, haze, rain
    and night as the weather says.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: ``[steer, acceleration]``, as the teacher env.

    ## Observation Space
    A flat ``Dict``:

    | key | space | meaning |
    |---|---|---|
    | ``rgb_left``, ``rgb_front``, ``rgb_right`` | ``Box(0, 255, (3, H, W), uint8)`` | camera images, channels first; 480 x 270 by default (``camera_size``) |
    | ``goal`` | ``Box(-inf, inf, (2,), float32)`` | next sparse route point, ego frame, metres, with GNSS noise |
    | ``command`` | ``Discrete(6)`` | 0 LEFT, 1 RIGHT, 2 STRAIGHT, 3 LANEFOLLOW, 4 CHANGELANELEFT, 5 CHANGELANERIGHT |
    | ``speed`` | ``Box(0, inf, (1,), float32)`` | ego speed, m/s |

    The rig is public before ``reset``: ``env.unwrapped.cameras`` lists the left,
    front and right cameras with ``name``, ``intrinsics`` (3x3 K), ``extrinsics``
    (4x4, ego frame -> camera frame; camera x right, y down, z forward) and
    ``project(points_ego)``. Default (CaT): yaws +60, 0, -60 degrees, 64 degree
    horizontal field of view, 1.5 m behind the ego centre, 2.0 m high.

    ## Rewards, Starting State, Episode End
    As ``CatUrban-Teacher-v0``.

    ## Arguments
    The teacher's settings, and for the cameras: ``weather`` (one of the 36
    weather x daylight names, e.g. ``ClearNoon``, ``HardRainSunset``; see
    ``cat_gym.WEATHER_NAMES``), ``camera_size`` ((width, height)), ``camera_rig``
    (dict overriding ``yaws_deg``, ``fov_deg``, ``x_m``, ``y_m``, ``z_m``,
    ``pitch_deg``), ``preset`` (``paper``: 480 x 270;
    ``cpu``: 160 x 90 images, a 96 px BEV). Unknown keys or values raise
    ``ValueError`` listing the valid ones. ``reset(options={"weather": name})`` or
    ``env.unwrapped.set_weather(name)`` change the weather.
    ``render_mode="rgb_array"`` gives the three views side by side above the
    colour BEV.

    ## Version History
    * v0: first version.
    """

    renders_cameras = True

    def _observation_spaces(self) -> dict[str, spaces.Space]:
        width, height = self.settings.camera_size
        out: dict[str, spaces.Space] = {name: spaces.Box(0, 255, shape=(3, height, width), dtype=np.uint8) for name in CAMERA_NAMES}
        out.update(super()._observation_spaces())
        return out

    def _observation(self) -> dict[str, Any]:
        images = self._render_cameras()
        self._last_images = images
        obs: dict[str, Any] = dict(images)
        obs.update(super()._observation())
        return obs


class CatUrbanBothEnv(CatUrbanStudentEnv, CatUrbanTeacherEnv):
    """
    ## Description
    ``CatUrban-Both-v0``: the union of the teacher's and the student's observations
    of one drive (``bev``, ``rgb_left``, ``rgb_front``, ``rgb_right``, ``goal``,
    ``command``, ``speed``), for data collection and distillation. Everything else,
    settings included, is as in ``CatUrban-Student-v0`` and ``CatUrban-Teacher-v0``.

    ## Version History
    * v0: first version.
    """
