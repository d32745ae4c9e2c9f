"""Training configs as command lines: flags generated from a config dataclass, and back.

Each learned agent's training config is a dataclass whose fields carry a docstring
(the string literal right below the field, as in CleanRL's argument dataclasses).
``add_config_flags`` turns every field into a ``--field-name`` flag whose help is that
docstring, ``config_from_args`` builds the config from parsed arguments (flags not
given keep the dataclass default), and ``command_line`` writes the flags of the fields
that differ from a reference config, so a recorded command parses back to the same
settings. The command line depends on this module and the trainers, never the reverse.

Field types understood: ``str``, ``int``, ``float``, ``bool`` (``--name`` / ``--no-name``),
their ``X | None`` forms (``None`` is written as an absent flag), and
``dict | None`` (a JSON object).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import shlex
import textwrap
import typing
from collections.abc import Iterable
from functools import lru_cache
from typing import Any


def flag_name(field: str) -> str:
    """``bev_channels`` -> ``--bev-channels``."""
    return "--" + field.replace("_", "-")


@lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of dataclass ``cls`` and of its bases (the string literal right below the field)."""
    docs: dict[str, str] = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (a frozen app): flags without help
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, body[1:] + [None]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id in names and isinstance(after, ast.Expr) \
                    and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _kind(cls: type, field: dataclasses.Field) -> str:
    """``str``, ``int``, ``float``, ``bool`` or ``dict`` of a field's (possibly optional) type."""
    hints = typing.get_type_hints(cls)
    hint = hints[field.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    base = typing.get_origin(args[0]) or args[0]
    if base in (str, int, float, bool, dict):
        return base.__name__
    raise TypeError(f"{cls.__name__}.{field.name}: a flag of type {hint} is not supported")


def _parse_json_object(text: str) -> dict:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def add_config_flags(parser: argparse.ArgumentParser, cls: type, skip: Iterable[str] = ()) -> None:
    """A flag for every field of dataclass ``cls`` (but ``skip``), its help the field's docstring.

    Flags default to None (not given), so ``config_from_args`` keeps the dataclass's own
    default for them; a ``bool`` field is ``--name`` / ``--no-name``."""
    docs = field_docs(cls)
    skip = set(skip)
    for field in dataclasses.fields(cls):
        if field.name in skip or not field.init:
            continue
        kind = _kind(cls, field)
        default = field.default if field.default is not dataclasses.MISSING else None
        help_text = docs.get(field.name, "")
        if kind == "bool":
            parser.add_argument(flag_name(field.name), dest=field.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text.replace("%", "%%"))
            continue
        converter = {"str": str, "int": int, "float": float, "dict": _parse_json_object}[kind]
        suffix = "" if default is None else f" (default {default})"
        parser.add_argument(flag_name(field.name), dest=field.name, type=converter, default=None, help=(help_text + suffix).replace("%", "%%"))


def config_from_args(cls: type, args: argparse.Namespace, **fixed: Any):
    """An instance of dataclass ``cls`` from parsed arguments: every flag given sets its field."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if getattr(args, f.name, None) is not None}
    values.update(fixed)
    return cls(**values)


def command_line(prefix: str, cfg: Any, reference: Any, always: Iterable[str] = ()) -> str:
    """``prefix`` and a flag for each field of ``cfg`` in ``always`` or differing from ``reference``.

    A field whose value is None is left out (None is the absent flag)."""
    parts = [prefix]
    always = list(always)
    for name in always + [f.name for f in dataclasses.fields(cfg) if f.name not in always]:
        value = getattr(cfg, name)
        if value is None or (name not in always and value == getattr(reference, name)):
            continue
        if isinstance(value, bool):
            parts.append(flag_name(name) if value else "--no-" + flag_name(name)[2:])
            continue
        text = json.dumps(value) if isinstance(value, dict) else str(value)
        parts.append(f"{flag_name(name)} {shlex.quote(text)}")
    return " ".join(parts)
