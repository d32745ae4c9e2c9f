"""Worker processes that end with the process that started them; tasks driven in lockstep slots."""

from __future__ import annotations

import multiprocessing
import os
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any


def exit_with_parent(poll_s: float = 1.0) -> None:
    """In a worker process: end it (``os._exit``) as soon as its parent is gone.

    A parent killed by a signal runs no clean-up, and its spawned workers would go on driving
    routes for nobody; a daemon thread here checks every ``poll_s`` seconds whether this
    process's parent changed (re-parented to init or a subreaper when it died). The parent is
    the one multiprocessing started this worker from (``multiprocessing.parent_process``), not
    whoever is the parent by the time this runs: a parent that died while the worker was still
    importing is caught too, at once."""
    import multiprocessing

    started_by = multiprocessing.parent_process()
    parent = started_by.pid if started_by is not None and started_by.pid is not None else os.getppid()
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_in_slots(slots: int, next_task: Callable[[], Any], start: Callable[[Any, int], Any], step: Callable[[list], list],
                 emit: Callable[[dict], None]) -> None:
    """Drive the tasks ``next_task()`` hands out (None: no more) in up to ``slots`` lockstep slots.

    ``start(task, slot)`` returns a drive under way, or a dict (the record of a task that
    ended before its first step: a failure); ``step(drives)`` advances every active drive by
    one tick (one batched forward pass of a learned agent) and returns ``(drive, record)`` for
    those that ended. A slot whose drive ended takes the next task at once; ``emit(record)``
    is called as each task ends."""
    drives: list[Any] = [None] * slots
    more = True
    while True:
        for slot in range(slots):
            while more and drives[slot] is None:
                task = next_task()
                if task is None:
                    more = False
                    break
                started = start(task, slot)
                if isinstance(started, dict):
                    emit(started)
                else:
                    drives[slot] = started
        active = [d for d in drives if d is not None]
        if not active:
            return
        for drive, record in step(active):
            drives[drives.index(drive)] = None
            emit(record)


def run_worker_processes(count: int, target: Callable[..., None], args: tuple, todo: Sequence, finish: Callable[[Any], None],
                         what: str) -> None:
    """``count`` spawned processes ``target(*args, tasks, results)`` take ``todo`` from a queue, put each result on
    ``results`` and None when done; ``finish(result)`` is called here as each arrives. RuntimeError (``what`` names the
    work, which the same command resumes) if every worker died first."""
    ctx = multiprocessing.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    count = min(count, len(todo))
    for task in todo:
        tasks.put(task)
    for _ in range(count):
        tasks.put(None)
    processes = [ctx.Process(target=target, args=(*args, tasks, results), daemon=True) for _ in range(count)]
    for process in processes:
        process.start()
    try:
        running = count
        while running:
            try:
                result = results.get(timeout=10.0)
            except queue.Empty:
                if not any(process.is_alive() for process in processes):
                    raise RuntimeError(f"the workers of {what} died before its last task finished: run the same command again "
                                       "to resume") from None
                continue
            if result is None:
                running -= 1
            else:
                finish(result)
    finally:
        for process in processes:
            process.join(timeout=5)
            if process.is_alive():
                process.terminate()
