"""Files written whole or not at all: a kill never leaves a half-written result behind."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def atomic_write_json(path: str | os.PathLike, data: Any) -> None:
    """``data`` as indented JSON to a temporary file beside ``path``, then renamed onto it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
