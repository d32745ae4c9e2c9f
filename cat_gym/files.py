"""Files written whole or not at all: a kill never leaves a half-written result behind."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed onto ``path`` when the block ends,
    removed when it raises. Its name ends with ``suffix`` (``".png"`` for a writer that picks the
    format from the name, ``".partial"`` where stale partial files are swept)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_json(path: str | os.PathLike, data: Any) -> None:
    """``data`` as indented JSON to a temporary file beside ``path``, then renamed onto it."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2))
