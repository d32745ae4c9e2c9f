"""The trained teacher as a benchmark agent: BEV in, waypoints of the observed command's branch,
``[steer, acceleration]`` from the shared ``WaypointController``.

``load_agent("teacher", checkpoint=...)``; without a checkpoint it loads the one the
project ships (``SHIPPED_CHECKPOINT``, the ``cpu`` teacher on the ``full`` BEV). The
env it needs follows from the checkpoint: ``env_settings`` holds the BEV channel
set, size and resolution the model was trained on, and ``cat-gym evaluate`` builds
``CatUrban-Teacher-v0`` with them.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.bev_guard import GUARD_BRAKES, GUARD_REASONS
from policies.controller import WaypointController

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "teacher_cpu_full.pt"
"""The teacher shipped with the project (``cat-gym train teacher --preset cpu --bev-channels full``, its ``best.pt``)."""


def load_teacher(path: str | os.PathLike):
    """(model in eval mode, checkpoint dict) from a teacher checkpoint, read with ``weights_only=True``."""
    from cat_gym.training.common import load_checkpoint
    from policies.teacher import Teacher, TeacherConfig

    ckpt = load_checkpoint(path, kind="teacher")
    model = Teacher(TeacherConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    model.eval()
    return model, ckpt


def make_guard(guard: bool | Mapping[str, Any] | None, env_settings: Mapping[str, Any]):
    """The ``BevGuard`` of a ``guard`` argument (see ``TeacherAgent``) for a BEV of
    ``env_settings`` (``bev_channels``, ``bev_size``, ``pixels_per_meter``), or None."""
    from policies.bev_guard import (PEDESTRIAN_CORRIDOR, PEDESTRIAN_ZONE, RED_LINE_CORRIDOR, SIDE_ZONE, VEHICLE_AHEAD_CORRIDOR, VEHICLE_CORRIDOR,
                                    BevGuard, Corridor, PedestrianZone, SideZone)

    if guard is None or guard is False:
        return None
    if guard is True:
        guard = {"pedestrians": {}, "red_lights": {}, "vehicles_ahead": {}, "pedestrians_beside": {}}
    keys = ("pedestrians", "red_lights", "vehicles", "vehicles_ahead", "beside", "pedestrians_beside")
    if not isinstance(guard, Mapping) or set(guard) - set(keys):
        raise ValueError(f"guard={guard!r} is invalid: expected true, false, or a dict with keys {', '.join(map(repr, keys))}")
    corridors = {}
    for key, default in (("pedestrians", PEDESTRIAN_CORRIDOR), ("red_lights", RED_LINE_CORRIDOR), ("vehicles", VEHICLE_CORRIDOR),
                         ("vehicles_ahead", VEHICLE_AHEAD_CORRIDOR), ("beside", SIDE_ZONE), ("pedestrians_beside", PEDESTRIAN_ZONE)):
        fields = guard.get(key)
        if fields is None:
            corridors[key] = None
            continue
        kind = {"beside": SideZone, "pedestrians_beside": PedestrianZone}.get(key, Corridor)
        names = [f.name for f in dataclasses.fields(kind)]
        if not isinstance(fields, Mapping):
            raise ValueError(f"guard[{key!r}]={fields!r} is invalid: expected a dict of {kind.__name__} fields")
        unknown = set(fields) - set(names)
        if unknown:
            raise ValueError(f"guard[{key!r}] has unknown fields {sorted(unknown)}: expected {', '.join(names)}")
        corridors[key] = dataclasses.replace(default, **fields)
    return BevGuard(env_settings["bev_channels"], env_settings["bev_size"], env_settings["pixels_per_meter"], **corridors)


def make_route_keeper(route_keeper: bool | Mapping[str, Any] | None, env_settings: Mapping[str, Any]):
    """The ``RouteKeeper`` of a ``route_keeper`` argument (see ``TeacherAgent``) for a BEV of
    ``env_settings``, or None."""
    from policies.route_keeper import RouteKeeper

    if route_keeper is None or route_keeper is False:
        return None
    if route_keeper is True:
        from policies.bev_guard import route_channel

        if route_channel(env_settings["bev_channels"]) is None:
            return None  # the default on a BEV without a route channel (basic): nothing to keep to
        route_keeper = {}
    if not isinstance(route_keeper, Mapping):
        raise ValueError(f"route_keeper={route_keeper!r} is invalid: expected true, false, or a dict of RouteKeeper arguments")
    names = ("max_offset_m", "band_m", "min_aim_m")
    unknown = set(route_keeper) - set(names)
    if unknown:
        raise ValueError(f"route_keeper has unknown fields {sorted(unknown)}: expected {', '.join(names)}")
    return RouteKeeper(env_settings["bev_channels"], env_settings["bev_size"], env_settings["pixels_per_meter"], **route_keeper)


class TeacherAgent:
    """The privileged teacher driving through ``WaypointController``.

    Args:
        checkpoint: a teacher checkpoint (``best.pt`` of ``cat-gym train teacher``);
            None: ``SHIPPED_CHECKPOINT``.
        threads: torch threads of this process (0 keeps torch's default). One sample
            per tick gains nothing from more, and evaluation runs one worker per core.
        controller: keyword arguments of ``WaypointController``.
        brake_threshold: with a brake classifier (``TeacherConfig.brake_head``), the agent
            brakes when its probability is above this (whatever the waypoints say);
            None or above 1 ignores the classifier.
        creep_over_brake: whether the controller's creep rule (roll forward after a long
            stop) may override the classifier's brake (True, as before 2026-12-14); False
            makes the classifier's stop a ``hold``: the car creeps only past plans that stop.
        guard: a ``policies.bev_guard.BevGuard`` stop from the agent's own BEV (a pedestrian
            or a red stop line just ahead of the bumper, and while creeping a vehicle) as a
            controller ``hold``, and a vehicle within stopping distance of the ego (not creeping) as
            a plain brake: ``{"pedestrians": {...}, "red_lights": {...},
            "vehicles": {...}, "vehicles_ahead": {...}}`` with ``Corridor`` fields (an
            empty dict takes the default corridor, ``None`` or a missing key watches
            nothing); ``True`` (the default since 2026-12-16) watches the default pedestrian
            and red-line corridors; None or False: no guard (as every teacher result
            recorded before, whose commands say ``"guard": false``); since 2026-12-17 it
            watches the vehicles-ahead corridor too (results recorded before with the
            default guard say ``{"pedestrians": {}, "red_lights": {}}``), and since 2026-12-19
            the zone for pedestrians beside it (``"pedestrians_beside"``:
            ``PedestrianZone`` fields; its stop is a pause by default, see ``guard_pauses``;
            ``results/pedestrian_beside/``;
            results recorded before with the default guard say ``{"pedestrians": {},
            "red_lights": {}, "vehicles_ahead": {}}``). The zone for vehicles beside the
            ego (``"beside"``: ``SideZone`` fields) is watched only when asked for
            (``results/lane_change/``).
        guard_pauses: the guard's reasons (``"pedestrian"``, ``"red_light"``, ``"vehicle"``,
            ``"vehicle_ahead"``, ``"vehicle_beside"``, ``"pedestrian_beside"``)
            that make the controller ``pause`` instead of ``hold``: the same stop, but the
            time stood keeps counting towards the creep rule. Since 2026-12-17 the default
            pauses at red stop lines: green lasts 10 s, less than the creep rule's 20 s
            wait, so a wait restarted on every red never let the car creep out of a
            deadlock at a signalised junction. Since 2026-12-19 it pauses for pedestrians
            beside the ego too: one that walks to and fro by the flank restarted a hold's
            wait each time it came back (``results/pedestrian_beside/``; results recorded
            before with the zone say ``["red_light"]``). ``[]``: every stop is a hold (as
            in every guarded teacher result recorded before 2026-12-17, whose commands say so).
            ``"vehicle_ahead"`` and ``"vehicle_beside"`` are plain brakes unless named here.
        beside_give_up_s: with ``"vehicle_beside"`` in ``guard_pauses``, the seconds it may
            pause the car (counted since the car last moved at 0.5 m/s or more) before it
            becomes a plain brake again, which the creep rule overrides (a car that stands
            for the ego beside it waits for the ego in turn); None: no limit.
        beside_release_m: with ``beside_give_up_s``, what giving up means: None (as in
            ``results/lane_change/beside_pause_longest6_rep0.json``), a plain brake, and the
            pause comes back as soon as the car has moved at 0.5 m/s (the creep rule's 1 m/s
            does), so a car standing for the ego held it again after every creep; metres:
            the zone counts only moving vehicles (``BevGuard(beside_standing=False)``)
            until the car has driven this far since it gave up: it drives past the
            standing car it waited for, and still waits for one coming.
        route_keeper: a ``policies.route_keeper.RouteKeeper`` that moves the plan back
            towards the route (read off the BEV's route channel) when the controller's aim
            waypoint strays more than ``max_offset_m`` from it: ``True`` (its defaults),
            a dict of its arguments (``max_offset_m``, ``band_m``, ``min_aim_m``), or
            None / False: the model's plan as it is (as in every teacher result recorded
            before 2026-12-17, whose commands say ``"route_keeper": false``). On by default;
            ``True`` on a BEV without a route channel (``basic``) keeps nothing, a dict raises.

    After each ``act``, ``info`` holds the chosen branch's ``waypoints`` (10, 2), the
    command head's probabilities ``command_probs`` (6,), with a brake classifier
    ``brake_prob``, with a guard ``guard`` (its reason to stop, or None), and with a
    route keeper ``route_offset_m`` (the model's aim point's distance from the route,
    where it was measured; ``waypoints`` stay the model's, before the keeper's move).
    """

    name = "teacher"
    observation = "teacher"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, controller: Mapping[str, Any] | None = None,
                 brake_threshold: float | None = 0.5, creep_over_brake: bool = True,
                 guard: bool | Mapping[str, Any] | None = True, route_keeper: bool | Mapping[str, Any] | None = True,
                 guard_pauses: Sequence[str] = ("red_light", "pedestrian_beside"), beside_give_up_s: float | None = None,
                 beside_release_m: float | None = None):
        from cat_gym.training.common import set_threads

        path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
        if not path.is_file():
            if checkpoint is None:
                raise FileNotFoundError(f"the shipped teacher checkpoint {path} is not there yet: train one with "
                                        "`cat-gym train teacher --data data/train --preset cpu --bev-channels full --out runs/teacher` "
                                        "and pass --checkpoint runs/teacher/best.pt (or copy that file to the path above)")
            raise FileNotFoundError(f"no teacher checkpoint at {path}")
        if brake_threshold is not None and (isinstance(brake_threshold, bool) or not isinstance(brake_threshold, (int, float))
                                            or not brake_threshold >= 0.0):
            raise ValueError(f"brake_threshold={brake_threshold!r} is invalid: expected a probability >= 0 (or None to ignore the classifier)")
        self.brake_threshold = None if brake_threshold is None else float(brake_threshold)
        if type(creep_over_brake) is not bool:
            raise ValueError(f"creep_over_brake={creep_over_brake!r} is invalid: expected true or false")
        self.creep_over_brake = creep_over_brake
        set_threads(threads)
        self.checkpoint = str(path)
        self.model, _ = load_teacher(path)
        self.config = self.model.cfg
        self.env_settings: dict[str, Any] = self.config.env_settings()
        self.controller = WaypointController(**dict(controller or {}))
        self.guard = make_guard(guard, self.env_settings)
        self.route_keeper = make_route_keeper(route_keeper, self.env_settings)
        if isinstance(guard_pauses, str) or not all(reason in GUARD_REASONS for reason in guard_pauses):
            raise ValueError(f"guard_pauses={guard_pauses!r} is invalid: expected a list of {', '.join(GUARD_REASONS)}")
        self.guard_pauses = frozenset(guard_pauses)
        if beside_give_up_s is not None and (isinstance(beside_give_up_s, bool) or not isinstance(beside_give_up_s, (int, float))
                                             or not beside_give_up_s >= 0.0):
            raise ValueError(f"beside_give_up_s={beside_give_up_s!r} is invalid: expected seconds >= 0 or None")
        self.beside_give_up_s = None if beside_give_up_s is None else float(beside_give_up_s)
        if beside_release_m is not None and (isinstance(beside_release_m, bool) or not isinstance(beside_release_m, (int, float))
                                             or not beside_release_m > 0.0):
            raise ValueError(f"beside_release_m={beside_release_m!r} is invalid: expected metres > 0 or None")
        self.beside_release_m = None if beside_release_m is None else float(beside_release_m)
        self._beside_paused_s = 0.0
        self._released_m: float | None = None  # metres driven since giving up (beside_release_m), None: not given up
        self.info: dict[str, Any] = {}

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` arguments rendering this agent's observation (open-loop evaluation)."""
        return self.config.dataset_settings()

    def reset(self, env) -> None:
        self.controller.reset()
        self._beside_paused_s = 0.0
        self._released_m = None
        self.info = {}

    @torch.no_grad()
    def predict_waypoints(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, 10, 2) ego-frame waypoints of each sample's command from a batch of ``bev``, ``speed``, ``goal``, ``command``."""
        from policies.teacher import select_command

        out = self.model(torch.as_tensor(batch["bev"]), torch.as_tensor(batch["speed"]), torch.as_tensor(batch["goal"]))
        return select_command(out["waypoints"], torch.as_tensor(batch["command"]))

    @torch.no_grad()
    def act(self, env, obs: Mapping[str, Any] | None = None) -> np.ndarray:
        if obs is None or "bev" not in obs:
            raise ValueError("the teacher agent needs the teacher observation (bev, goal, command, speed) of CatUrban-Teacher-v0")
        bev = torch.from_numpy(np.ascontiguousarray(obs["bev"]))[None]
        speed = torch.as_tensor(np.asarray(obs["speed"], np.float32).reshape(1, 1))
        goal = torch.as_tensor(np.asarray(obs["goal"], np.float32).reshape(1, 2))
        command = int(obs["command"])
        speed_mps = float(speed[0, 0])
        out = self.model(bev, speed, goal)
        waypoints = out["waypoints"][0, command].numpy().astype(np.float64)
        self.info = {"waypoints": waypoints, "command_probs": torch.sigmoid(out["command_logits"][0]).numpy()}
        brake = False
        if "brake_logit" in out:
            self.info["brake_prob"] = float(torch.sigmoid(out["brake_logit"][0]))
            brake = self.brake_threshold is not None and self.info["brake_prob"] > self.brake_threshold
        hold = brake and not self.creep_over_brake
        if self.route_keeper is not None:
            waypoints, offset = self.route_keeper(obs["bev"], waypoints, self.controller.aim_point_index(waypoints))
            if offset is not None:
                self.info["route_offset_m"] = offset
        pause = False
        if self.guard is not None:
            if self._released_m is not None:
                self._released_m += speed_mps * self.controller.dt_s
                if self._released_m >= self.beside_release_m:
                    self._released_m = None
            reason = self.guard(obs["bev"], waypoints, creeping=self.controller.creeping(speed_mps), speed_mps=speed_mps,
                                beside_standing=self._released_m is None)
            self.info["guard"] = reason
            if speed_mps >= 0.5:
                self._beside_paused_s = 0.0
            gave_up = False
            if reason == "vehicle_beside" and reason in self.guard_pauses and self.beside_give_up_s is not None \
                    and self._released_m is None:  # (given up, the zone counted only moving vehicles: a pause as any other)
                self._beside_paused_s += self.controller.dt_s
                gave_up = self._beside_paused_s > self.beside_give_up_s
                if gave_up and self.beside_release_m is not None:
                    self._released_m, self._beside_paused_s, reason, gave_up = 0.0, 0.0, None, False
            if self._released_m is not None:
                self.info["beside_released_m"] = self._released_m
            if reason in self.guard_pauses and not gave_up:
                pause = True
            elif reason in GUARD_BRAKES:  # a plain brake, as the classifier's
                brake = True
                hold = hold or not self.creep_over_brake
            elif reason is not None:
                hold = True
        return self.controller.control(waypoints, speed_mps, brake=brake, hold=hold, pause=pause)
