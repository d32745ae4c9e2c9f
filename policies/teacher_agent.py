"""The trained teacher as benchmark agents: BEV in, waypoints of the observed command's branch,
``[steer, acceleration]`` from the shared ``WaypointController``.

* ``teacher`` (``TeacherAgent``): the model alone, with what every learned agent may add
  (DESIGN section 5): the shared controller with its speed cap and creep rule, and the
  model's own brake classifier.
* ``teacher_rules`` (``TeacherRulesAgent``): the same model inside hand-written rules
  that read its BEV (``policies.bev_guard.BevGuard``, ``policies.route_keeper.RouteKeeper``):
  a separate, labelled row.

``load_agent("teacher", checkpoint=...)``; without a checkpoint they load the one the
project ships (``SHIPPED_CHECKPOINT``, the ``cpu`` teacher on the ``full`` BEV). The
env they need follows from the checkpoint: ``env_settings`` holds the BEV channel
set, size and resolution the model was trained on, and ``cat-gym evaluate`` builds
``CatUrban-Teacher-v0`` with them. ``act_batch`` drives several envs with one forward
pass (``cat-gym evaluate``'s lockstep workers).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.config_checks import check_positive_ints
from policies.controller import WaypointController

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "teacher_cpu_full.pt"
"""The teacher shipped with the project (``cat-gym train teacher --preset cpu --bev-channels full``, its ``best.pt``)."""
SHIPPED_TEACHERS = {"full": SHIPPED_CHECKPOINT, **{channels: SHIPPED_CHECKPOINT.parent / f"teacher_cpu_{channels}.pt"
                                                    for channels in ("basic", "history", "forecast")}}
"""The shipped teacher of each BEV channel set (results/teacher_cpu_CHANNELS.md)."""


def checkpoint_path(checkpoint: str | os.PathLike | None, shipped: Path, name: str, train_hint: str) -> Path:
    """The checkpoint a learned agent loads: ``checkpoint``, or its ``shipped`` one when None; FileNotFoundError when
    the file is not there (for the shipped one, with the command ``train_hint`` that makes it)."""
    path = Path(checkpoint) if checkpoint is not None else shipped
    if not path.is_file():
        if checkpoint is None:
            raise FileNotFoundError(f"the shipped {name} checkpoint {path} is not there yet: train one with `{train_hint}` and pass "
                                    "--checkpoint with its best.pt (or copy that file to the path above)")
        raise FileNotFoundError(f"no {name} checkpoint at {path}")
    return path


def shipped_teacher(bev_channels: str) -> Path:
    """The shipped teacher checkpoint of a BEV channel set; ValueError for one the project does not ship."""
    if bev_channels not in SHIPPED_TEACHERS:
        raise ValueError(f"no shipped teacher on the {bev_channels!r} BEV (shipped: {', '.join(SHIPPED_TEACHERS)}): train one with "
                         f"`cat-gym train teacher --bev-channels {bev_channels}` and pass its best.pt as --teacher")
    return SHIPPED_TEACHERS[bev_channels]


def load_teacher(path: str | os.PathLike):
    """(model in eval mode, checkpoint dict) from a teacher checkpoint, read with ``weights_only=True``;
    ValueError for a file ``load_checkpoint`` refuses or weights that do not fit their model config."""
    from cat_gym.training.common import load_model
    from policies.teacher import Teacher, TeacherConfig

    return load_model(path, "teacher", lambda config: Teacher(TeacherConfig.from_dict(config)))


def make_guard(guard: bool | Mapping[str, Any] | None, env_settings: Mapping[str, Any]):
    """The ``BevGuard`` of a ``guard`` argument (see ``TeacherRulesAgent``) for a BEV of
    ``env_settings`` (``bev_channels``, ``bev_size``, ``pixels_per_meter``), or None."""
    from policies.bev_guard import (
        PEDESTRIAN_CORRIDOR,
        PEDESTRIAN_ZONE,
        RED_LINE_CORRIDOR,
        VEHICLE_AHEAD_CORRIDOR,
        VEHICLE_CORRIDOR,
        BevGuard,
        Corridor,
        PedestrianZone,
    )

    if guard is None or guard is False:
        return None
    if guard is True:
        guard = {"pedestrians": {}, "red_lights": {}, "vehicles_ahead": {}, "pedestrians_beside": {}}
    keys = ("pedestrians", "red_lights", "vehicles", "vehicles_ahead", "pedestrians_beside")
    if not isinstance(guard, Mapping) or set(guard) - set(keys):
        raise ValueError(f"guard={guard!r} is invalid: expected true, false, or a dict with keys {', '.join(map(repr, keys))}")
    corridors = {}
    for key, default in (("pedestrians", PEDESTRIAN_CORRIDOR), ("red_lights", RED_LINE_CORRIDOR), ("vehicles", VEHICLE_CORRIDOR),
                         ("vehicles_ahead", VEHICLE_AHEAD_CORRIDOR), ("pedestrians_beside", PEDESTRIAN_ZONE)):
        fields = guard.get(key)
        if fields is None:
            corridors[key] = None
            continue
        kind = PedestrianZone if key == "pedestrians_beside" else Corridor
        names = [f.name for f in dataclasses.fields(kind)]
        if not isinstance(fields, Mapping):
            raise ValueError(f"guard[{key!r}]={fields!r} is invalid: expected a dict of {kind.__name__} fields")
        unknown = set(fields) - set(names)
        if unknown:
            raise ValueError(f"guard[{key!r}] has unknown fields {sorted(unknown)}: expected {', '.join(names)}")
        corridors[key] = dataclasses.replace(default, **fields)
    return BevGuard(env_settings["bev_channels"], env_settings["bev_size"], env_settings["pixels_per_meter"], **corridors)


def make_route_keeper(route_keeper: bool | Mapping[str, Any] | None, env_settings: Mapping[str, Any]):
    """The ``RouteKeeper`` of a ``route_keeper`` argument (see ``TeacherRulesAgent``) for a BEV of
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


def lockstep_batch(observations: Sequence[Mapping[str, Any]], keys: Sequence[str], size: int) -> dict[str, np.ndarray]:
    """The observations of the routes driven together as one forward batch of ``size`` samples, zero-padded: each of
    ``keys`` stacked, ``speed`` (size, 1) and ``goal`` (size, 2) float32, ``command`` (size,) int64; ValueError for more
    observations than ``size``. A learned agent's ``act_batch`` feeds it to its model."""
    if len(observations) > size:
        raise ValueError(f"{len(observations)} observations for a forward batch of {size}")
    first = observations[0]
    batch = {key: np.zeros((size, *np.shape(first[key])), np.asarray(first[key]).dtype) for key in keys}
    batch.update(speed=np.zeros((size, 1), np.float32), goal=np.zeros((size, 2), np.float32), command=np.zeros(size, np.int64))
    for k, obs in enumerate(observations):
        for key in keys:
            batch[key][k] = obs[key]
        batch["speed"][k] = np.asarray(obs["speed"], np.float32).reshape(1)
        batch["goal"][k] = np.asarray(obs["goal"], np.float32).reshape(2)
        batch["command"][k] = int(obs["command"])
    return batch


class LockstepTwins:
    """``spawn`` for a learned agent whose routes drive in lockstep (``act_batch``): it keeps its controller settings in
    ``_controller_kwargs`` and its per-drive state in ``controller``, ``info`` and what ``_spawned`` resets."""

    _controller_kwargs: dict[str, Any]

    def spawn(self):
        """An agent with the same model (shared, not copied) and a fresh controller and state:
        one per env of a lockstep batch (``act_batch``)."""
        twin = object.__new__(type(self))
        twin.__dict__.update(self.__dict__)
        twin.controller = WaypointController(**self._controller_kwargs)
        twin.info = {}
        twin._spawned()
        return twin

    def _spawned(self) -> None:
        """Fresh per-drive state of a ``spawn``ed twin (subclasses add theirs)."""


class TeacherAgent(LockstepTwins):
    """The privileged teacher's model alone, driving through ``WaypointController``.

    Args:
        checkpoint: a teacher checkpoint (``best.pt`` of ``cat-gym train teacher``);
            None: ``SHIPPED_CHECKPOINT``.
        threads: torch threads of this process (0 keeps torch's default). Evaluation runs
            one worker per core.
        controller: keyword arguments of ``WaypointController``.
        brake_threshold: with a brake classifier (``TeacherConfig.brake_head``), the agent
            brakes when its probability is above this (whatever the waypoints say; the
            controller's creep rule still frees a car that stands too long); None or above
            1 ignores the classifier.
        forward_batch: every forward pass runs on this many samples, the observations of
            the routes driven together (``act_batch``) padded with zeros. A sample's outputs
            at a fixed batch size do not depend on where it sits or what shares the pass,
            but differ in the last bits from another batch size, which a closed-loop drive
            amplifies: so a route drives the same whether it is evaluated alone or beside
            up to ``forward_batch - 1`` others.

    After each ``act``, ``info`` holds the chosen branch's ``waypoints`` (10, 2), the
    command head's probabilities ``command_probs`` (6,) and, with a brake classifier,
    ``brake_prob``.
    """

    name = "teacher"
    observation = "teacher"
    input_keys: tuple[str, ...] = ("bev",)
    """The observation keys the model reads before speed and goal (its ``forward``'s first arguments)."""
    shipped_checkpoint = SHIPPED_CHECKPOINT
    train_hint = "cat-gym train teacher --data data/train --preset cpu --bev-channels full --out runs/teacher"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, controller: Mapping[str, Any] | None = None,
                 brake_threshold: float | None = 0.5, forward_batch: int = 16):
        from cat_gym.training.common import set_threads

        path = checkpoint_path(checkpoint, self.shipped_checkpoint, self.name, self.train_hint)
        if brake_threshold is not None and (isinstance(brake_threshold, bool) or not isinstance(brake_threshold, (int, float))
                                            or not brake_threshold >= 0.0):
            raise ValueError(f"brake_threshold={brake_threshold!r} is invalid: expected a probability >= 0 (or None to ignore the classifier)")
        self.brake_threshold = None if brake_threshold is None else float(brake_threshold)
        self.forward_batch = forward_batch
        check_positive_ints(self, ("forward_batch",))
        set_threads(threads)
        self.checkpoint = str(path)
        self.model, _ = self.load_model(path)
        self.config = self.model.cfg
        self.env_settings: dict[str, Any] = self.config.env_settings()
        self._controller_kwargs = dict(controller or {})
        self.controller = WaypointController(**self._controller_kwargs)
        self.info: dict[str, Any] = {}

    @staticmethod
    def load_model(path: str | os.PathLike):
        """(model in eval mode, checkpoint dict) of ``path``."""
        return load_teacher(path)

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` arguments rendering this agent's observation (open-loop evaluation)."""
        return self.config.dataset_settings()

    def reset(self, env) -> None:
        self.controller.reset()
        self.info = {}

    @torch.no_grad()
    def predict(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor | None]:
        """``waypoints`` (B, 10, 2) in the ego frame of each sample's command and ``brake_prob`` (B,) of the brake
        classifier (None without one) from a batch of the model's ``input_keys``, ``speed``, ``goal`` and ``command``."""
        from policies.teacher import select_command

        out = self.model(*(torch.as_tensor(batch[key]) for key in self.input_keys), torch.as_tensor(batch["speed"]), torch.as_tensor(batch["goal"]))
        brake = torch.sigmoid(out["brake_logit"].float()).reshape(-1) if "brake_logit" in out else None
        return {"waypoints": select_command(out["waypoints"], torch.as_tensor(batch["command"])), "brake_prob": brake}

    def predict_waypoints(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, 10, 2) ego-frame waypoints of each sample's command (``predict``'s)."""
        return self.predict(batch)["waypoints"]

    def wants_brake(self, brake_prob: float | None) -> bool:
        """The brake classifier's wish: its probability above ``brake_threshold`` (never without a classifier or threshold)."""
        return brake_prob is not None and self.brake_threshold is not None and brake_prob > self.brake_threshold

    def would_brake(self, waypoints: np.ndarray, brake_prob: float | None) -> bool:
        """Whether this agent's controller brakes for a plan and brake probability (outside a creep): the brake
        classifier's wish, or a plan the controller takes for a stop (``WaypointController.plan_stops``)."""
        from policies.controller import plan_speed_mps

        return bool(self.wants_brake(brake_prob) or self.controller.plan_stops(plan_speed_mps(waypoints)))

    def act(self, env, obs: Mapping[str, Any] | None = None) -> np.ndarray:
        return type(self).act_batch([self], [obs])[0]

    @classmethod
    @torch.no_grad()
    def act_batch(cls, agents: Sequence[TeacherAgent], observations: Sequence[Mapping[str, Any]]) -> list[np.ndarray]:
        """One forward pass of the (shared) model for every agent's observation, then each
        agent's own control: the same actions as ``act`` on each alone (``forward_batch``)."""
        keys = cls.input_keys
        for obs in observations:
            if obs is None or any(key not in obs for key in keys):
                raise ValueError(f"the {cls.name} agent needs the observation keys {', '.join(keys)}, goal, command and speed "
                                 f"(the {cls.observation} observation)")
        n = len(observations)
        batch = lockstep_batch(observations, keys, agents[0].forward_batch)
        speed = batch["speed"]
        out = agents[0].model(*(torch.from_numpy(batch[key]) for key in keys), torch.from_numpy(speed), torch.from_numpy(batch["goal"]))
        waypoints = out["waypoints"][torch.arange(n), torch.from_numpy(batch["command"][:n])].numpy().astype(np.float64)
        command_probs = torch.sigmoid(out["command_logits"][:n]).numpy()
        brake_probs = torch.sigmoid(out["brake_logit"][:n]).numpy() if "brake_logit" in out else None
        actions = []
        for k, (agent, obs) in enumerate(zip(agents, observations)):
            agent.info = {"waypoints": waypoints[k], "command_probs": command_probs[k]}
            if brake_probs is not None:
                agent.info["brake_prob"] = float(brake_probs[k])
            actions.append(agent._control(obs, waypoints[k], float(speed[k, 0]), agent.wants_brake(agent.info.get("brake_prob"))))
        return actions

    def _control(self, obs: Mapping[str, Any], waypoints: np.ndarray, speed_mps: float, brake: bool) -> np.ndarray:
        """The action of the model's plan (``waypoints`` of the observed command, and its brake wish)."""
        return self.controller.control(waypoints, speed_mps, brake=brake)


class TeacherRulesAgent(TeacherAgent):
    """The teacher's model inside hand-written rules that read its BEV (agent ``teacher_rules``).

    Not a learned agent's row: the rules read privileged state the model observes (its
    BEV) beyond what DESIGN section 5 lets a learned agent add. They were found on the
    traces of longest6 drives, so its longest6 scores are not a held-out test.

    Args (besides ``TeacherAgent``'s):
        guard: a ``policies.bev_guard.BevGuard`` stop from the agent's own BEV: a pedestrian
            or a red stop line just ahead of the bumper, a vehicle while creeping, a vehicle
            within stopping distance (a plain brake), a pedestrian beside the ego that its side
            would sweep into: ``{"pedestrians": {...}, "red_lights": {...}, "vehicles": {...},
            "vehicles_ahead": {...}, "pedestrians_beside": {...}}`` with ``Corridor`` (or
            ``PedestrianZone``) fields (an empty dict takes the default, ``None`` or a missing
            key watches nothing); ``True``: the default pedestrian, red-line, vehicles-ahead
            corridors and the pedestrian zone; None or False: no guard.
        guard_pauses: the guard's reasons that make the controller ``pause`` instead of
            ``hold``: the same stop, but the time stood keeps counting towards the creep rule
            (red lines: green lasts 10 s, less than the creep rule's 20 s wait; pedestrians
            walking to and fro beside the ego). ``"vehicle_ahead"`` is a plain brake unless
            named here.
        route_keeper: a ``policies.route_keeper.RouteKeeper`` that moves the plan back
            towards the route (the BEV's route channel) when the controller's aim waypoint
            strays more than ``max_offset_m`` from it: ``True`` (its defaults), a dict of its
            arguments (``max_offset_m``, ``band_m``, ``min_aim_m``), or None / False.
            ``True`` on a BEV without a route channel (``basic``) keeps nothing.

    ``info`` adds ``guard`` (the guard's reason to stop, or None) and ``route_offset_m`` (the
    model's aim point's distance from the route, where it was measured; ``waypoints`` stay
    the model's, before the keeper's move).
    """

    name = "teacher_rules"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, controller: Mapping[str, Any] | None = None,
                 brake_threshold: float | None = 0.5, forward_batch: int = 16, guard: bool | Mapping[str, Any] | None = True,
                 route_keeper: bool | Mapping[str, Any] | None = True, guard_pauses: Sequence[str] = ("red_light", "pedestrian_beside")):
        from policies.bev_guard import GUARD_REASONS

        super().__init__(checkpoint=checkpoint, threads=threads, controller=controller, brake_threshold=brake_threshold,
                         forward_batch=forward_batch)
        self.guard = make_guard(guard, self.env_settings)
        self.route_keeper = make_route_keeper(route_keeper, self.env_settings)
        if isinstance(guard_pauses, str) or not all(reason in GUARD_REASONS for reason in guard_pauses):
            raise ValueError(f"guard_pauses={guard_pauses!r} is invalid: expected a list of {', '.join(GUARD_REASONS)}")
        self.guard_pauses = frozenset(guard_pauses)

    def _control(self, obs: Mapping[str, Any], waypoints: np.ndarray, speed_mps: float, brake: bool) -> np.ndarray:
        from policies.bev_guard import GUARD_BRAKES

        hold = pause = False
        if self.route_keeper is not None:
            waypoints, offset = self.route_keeper(obs["bev"], waypoints, self.controller.aim_point_index(waypoints))
            if offset is not None:
                self.info["route_offset_m"] = offset
        if self.guard is not None:
            reason = self.guard(obs["bev"], waypoints, creeping=self.controller.creeping(speed_mps), speed_mps=speed_mps)
            self.info["guard"] = reason
            if reason in self.guard_pauses:
                pause = True
            elif reason in GUARD_BRAKES:  # a plain brake, as the classifier's
                brake = True
            elif reason is not None:
                hold = True
        return self.controller.control(waypoints, speed_mps, brake=brake, hold=hold, pause=pause)
