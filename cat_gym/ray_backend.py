"""Running a command's tasks on Ray (``--backend ray`` of ``cat-gym evaluate`` and ``collect``).

``init_ray`` joins the cluster at ``address`` (or ``RAY_ADDRESS``), else starts a local
instance with ``workers`` CPUs. ``map_unordered`` creates ``workers`` actors of a plain
class (one CPU each: the class is built once per actor, so an agent and its envs load
once) and hands each the next item as soon as it returns the last, yielding results in
the order they finish. An item whose actor died (a lost node) is handed to a fresh actor,
``RETRIES`` times at most. The caller writes every result as it arrives, so a command
killed midway resumes as it does on the local backend.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from typing import Any

RETRIES = 3


def import_ray():
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'cat-gym[ray]'") from None
    return ray


def init_ray(workers: int, address: str | None = None) -> None:
    """Connect to Ray unless this process already is: the cluster at ``address`` or ``RAY_ADDRESS``,
    else a new local instance with ``workers`` CPUs."""
    ray = import_ray()
    if ray.is_initialized():
        return
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING)
    else:
        ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING)


def map_unordered(body: type, args: tuple, items: Sequence[Any], workers: int, address: str | None = None) -> Iterator[Any]:
    """``body(*args).run(item)`` of every item on ``workers`` Ray actors, yielded as each finishes."""
    ray = import_ray()
    init_ray(workers, address)
    actor_class = ray.remote(num_cpus=1)(body)
    actors = [actor_class.remote(*args) for _ in range(min(workers, len(items)))]
    waiting = list(range(len(items)))
    running: dict = {}
    tries: dict[int, int] = {}

    def hand(actor, k: int) -> None:
        running[actor.run.remote(items[k])] = (actor, k)

    try:
        for actor in actors:
            if waiting:
                hand(actor, waiting.pop(0))
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            actor, k = running.pop(ready[0])
            try:
                result = ray.get(ready[0])
            except ray.exceptions.RayActorError:
                tries[k] = tries.get(k, 0) + 1
                if tries[k] > RETRIES:
                    raise RuntimeError(f"Ray actors died {tries[k]} times on the same task: run the same command again to resume") from None
                actor = actor_class.remote(*args)
                actors.append(actor)
                hand(actor, k)
                continue
            yield result
            if waiting:
                hand(actor, waiting.pop(0))
    finally:
        for actor in actors:
            ray.kill(actor)
