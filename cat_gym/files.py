"""Files written whole or not at all: a kill never leaves a half-written result behind."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

PROJECT_ROOT = Path(__file__).resolve().parents[1]
"""The cat-gym checkout this runs from (the folder holding ``cat_gym/``, ``policies/``, ``results/``)."""


def shown_path(path: str | os.PathLike, outside: str = "as_given") -> str:
    """``path`` as a record or a caption shows it: relative to ``PROJECT_ROOT`` when it lies inside the project (the
    shipped checkpoints), so that no machine's folders end up in a shipped file; else as given (``outside="as_given"``)
    or its file name (``outside="name"``)."""
    if outside not in ("as_given", "name"):
        raise ValueError(f"outside must be 'as_given' or 'name', got {outside!r}")
    try:
        return Path(path).resolve().relative_to(PROJECT_ROOT).as_posix()
    except ValueError:
        return str(path) if outside == "as_given" else Path(path).name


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
