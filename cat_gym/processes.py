"""Worker processes that end with the process that started them."""

from __future__ import annotations

import os
import threading
import time


def exit_with_parent(poll_s: float = 1.0) -> None:
    """In a worker process: end it (``os._exit``) as soon as its parent is gone.

    A parent killed by a signal runs no clean-up, and its spawned workers would go on driving
    routes for nobody; a daemon thread here checks every ``poll_s`` seconds whether the
    parent process changed (re-parented to init or a subreaper when it died)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
