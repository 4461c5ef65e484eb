"""One loader for every YAML-backed config dataclass (scorer, dataset, study and robot configs).

``from_dict(cls, data)`` builds the dataclass ``cls`` from a mapping: a field whose type is a dataclass is
built from its own section, a list given for a tuple-typed field becomes a tuple, and a key that ``cls``
does not define raises ``UnknownKeyError`` naming the key and the valid ones. Values are validated by the
dataclass itself (its ``__post_init__``), as when it is built in Python.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from reranker.errors import InvalidInputError, UnknownKeyError

# (cls, section, where) -> the section as ``from_dict`` should read it (e.g. without a removed key)
Prepare = Callable[[type, dict[str, Any], str], dict[str, Any]]


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping a YAML file holds (an empty file: ``{}``)."""
    data = yaml.safe_load(Path(path).read_text())
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InvalidInputError(f"{path} must hold a mapping of config keys; got {type(data).__name__}")
    return data


def _is_tuple(hint: Any) -> bool:
    """``hint`` is ``tuple[...]``, or a union (``tuple[...] | None``) with one."""
    if typing.get_origin(hint) is tuple:
        return True
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is_tuple(h) for h in typing.get_args(hint))
    return False


def from_dict(cls: type, data: dict[str, Any], *, where: str = "", prepare: Prepare | None = None) -> Any:
    """Build dataclass ``cls`` from a nested mapping (see the module docstring); ``where`` names the section in
    messages (the top one: ``cls``'s name), ``prepare`` adapts each section before it is read."""
    if not isinstance(data, dict):
        raise InvalidInputError(f"config section '{where or cls.__name__}' must be a mapping; got "
                                f"{type(data).__name__}")
    if prepare is not None:
        data = prepare(cls, data, where)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise UnknownKeyError(f"unknown key(s) {unknown} in config section '{where or cls.__name__}'; "
                              f"valid keys: {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            kwargs[key] = from_dict(hint, value, where=f"{where}.{key}".lstrip("."), prepare=prepare)
        elif isinstance(value, list) and _is_tuple(hint):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise InvalidInputError(f"config section '{where or cls.__name__}': {e}") from e
