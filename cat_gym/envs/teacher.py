"""``CatUrban-Teacher-v0``: the privileged observation (BEV with safety hints)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium import spaces

from cat_gym.envs.urban import CatUrbanEnv


class CatUrbanTeacherEnv(CatUrbanEnv):
    """
    ## Description
    Urban driving in a procedurally built town with signalised junctions, dense
    traffic and pedestrians, seen through a privileged bird's-eye view (BEV) of the
    true world state, as the teacher of CaT (Coaching a Teachable Student, CVPR
    2023) and Roach see it. The agent follows a planned route to its end; the
    drive is scored with the CARLA leaderboard 1.0 rules (route completion,
    infraction penalty, driving score).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: ``[steer, acceleration]``. Steer > 0 turns right
    (CARLA's convention), full lock is 60 degrees of front-wheel angle.
    Acceleration > 0 is throttle (up to 4 m/s^2 from standstill), < 0 brake (up to
    8 m/s^2). Out-of-range values are clipped; NaN, inf or a wrong shape raise
    ``ValueError``. ``info["control"]`` reports the applied throttle, steer, brake.

    ## Observation Space
    A flat ``Dict``:

    | key | space | meaning |
    |---|---|---|
    | ``bev`` | ``Box(0, 255, (C, H, W), uint8)`` | BEV, channels of DESIGN section 4; C = 21 for ``full`` |
    | ``goal`` | ``Box(-inf, inf, (2,), float32)`` | next sparse route point, ego frame (x forward, y left), metres, with GNSS noise |
    | ``command`` | ``Discrete(6)`` | 0 LEFT, 1 RIGHT, 2 STRAIGHT, 3 LANEFOLLOW, 4 CHANGELANELEFT, 5 CHANGELANERIGHT |
    | ``speed`` | ``Box(0, inf, (1,), float32)`` | ego speed, m/s |

    The BEV is 192 x 192 px at 5 px/m by default (38.4 m square), the ego at the
    horizontal centre, 40 px above the bottom edge, facing up.

    ## Rewards
    Roach's shaped reward: ``1 - |v - v_desired| / 6`` (the desired speed, 6 m/s,
    lowered near vehicles, pedestrians and red lights), minus half the lateral
    distance to the route, minus the heading error (rad), -0.1 for steering changes
    above 0.01, and -1 at a failure ending (minus the speed as well for collision
    and red-light endings with ``terminate_on_infraction``).

    ## Starting State
    The ego stands at the start of the route. Background vehicles fill the town's
    spawn points (all for ``dense``, half for ``regular``), pedestrians walk its
    sidewalks, traffic lights start at random phases.

    ## Episode End
    Terminated on route completion (> 99 % and within 10 m of the end), route
    deviation (> 30 m off the route), blocked (speed < 0.1 m/s for 180 s) and
    timeout (0.8 s per metre of route + 5 s), the leaderboard rules; with
    ``terminate_on_infraction=True`` also on collisions and red lights. Truncated
    by the registered ``max_episode_steps``. At the end ``info["score"]`` holds the
    route's score record (DESIGN section 6).

    ## Arguments
    ``gym.make("CatUrban-Teacher-v0", **settings)``; every setting is validated, an
    unknown key raises ``ValueError`` listing the valid ones:
    ``town`` (Town01..Town08 or None: drawn from the seed), ``route`` (training
    route index or None: drawn from the seed), ``traffic`` (empty, regular,
    dense), ``weather``, ``bev_channels`` (basic, history, forecast, full),
    ``bev_size``, ``pixels_per_meter``, ``camera_size``, ``num_vehicles``,
    ``num_pedestrians``, ``route_length_m``, ``terminate_on_infraction``,
    ``desired_speed_mps``, ``gnss_noise_m``, ``sudden_crossings``;
    ``render_mode="rgb_array"`` gives a colour BEV. ``reset(options={"route": r})``
    drives a given ``Route`` or training route index for one episode.

    ## Version History
    * v0: first version.
    """

    def _observation_spaces(self) -> dict[str, spaces.Space]:
        s = self.settings
        from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS

        channels = len(BEV_CHANNEL_PRESETS[s.bev_channels])
        out = {"bev": spaces.Box(0, 255, shape=(channels, s.bev_size, s.bev_size), dtype=np.uint8)}
        out.update(super()._observation_spaces())
        return out

    def _observation(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        obs = {"bev": self._bev_renderer().render(list(self.world.history), self._route_ahead())}
        self.profile["bev"] += time.perf_counter() - t0
        obs.update(super()._observation())
        return obs
