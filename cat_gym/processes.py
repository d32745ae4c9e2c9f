"""Worker processes that end with the process that started them."""

from __future__ import annotations

import os
import threading
import time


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
