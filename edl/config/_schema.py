"""Checking a scenario table against its schema: unknown keys and wrong types, with messages that name the
table, the key and the known keys (every table's owner uses these, so all tables speak alike)."""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, TypeAdapter, ValidationError

from edl.config.quantities import quantity_of, with_range
from edl.errors import ScenarioError


def unknown_key_message(table: str, key: str, known) -> str:
    return f"[{table}] unknown key {key!r} (known keys: {', '.join(known)})"


def check_mapping(table: str, data: Any) -> dict:
    if not isinstance(data, Mapping):
        raise ScenarioError(f"[{table}] = {data!r}: expected a table")
    return dict(data)


def check_known(table: str, data: Mapping, known) -> None:
    """ScenarioError naming the first key of ``data`` not in ``known``."""
    known = list(known)
    for key in data:
        if key not in known:
            raise ScenarioError(unknown_key_message(table, str(key), known))


@functools.cache
def _field_adapters(cls: type) -> dict[str, TypeAdapter]:
    hints = typing.get_type_hints(cls, include_extras=True)  # keep the quantity types' checks
    return {f.name: TypeAdapter(hints[f.name]) for f in dataclasses.fields(cls)}


def _type_name(hint) -> str:
    q = quantity_of(hint)
    if q is not None:
        return f"{q.kind} in {q.range_text}"
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def check_dataclass_table(table: str, cls: type, data: Any) -> dict:
    """Check ``data`` (a TOML table) against the fields of dataclass ``cls``: unknown keys and value types.

    Returns ``data`` unchanged (a plain dict): the caller builds ``cls(**data)``, whose own checks (ranges)
    then run on exactly the values given. A string where the field is not a string is refused (pydantic's lax
    mode would read ``"2"`` as a number; the dataclass would not). Numbers are checked by the fields'
    quantity types (:mod:`edl.config.quantities`: finite, in range, not a boolean); a whole float given for an
    integer field (``3.0``) is passed on as the integer.
    """
    data = check_mapping(table, data)
    adapters = _field_adapters(cls)
    check_known(table, data, adapters)
    for key, value in data.items():
        try:
            out = adapters[key].validate_python(value)
        except ValidationError as exc:
            raise ScenarioError(f"[{table}] {key} = {value!r}: {exc.errors()[0]['msg']}") from exc
        if isinstance(value, str) and not isinstance(out, str):
            hint = typing.get_type_hints(cls, include_extras=True)[key]
            raise ScenarioError(f"[{table}] {key} = {value!r}: expected {_type_name(hint)}, not a string")
        if isinstance(value, float) and isinstance(out, int) and not isinstance(out, bool):
            data[key] = out
    return data


def check_model_table(table: str, model: type[BaseModel], data: Any) -> Any:
    """Validate ``data`` into pydantic ``model`` (``extra="forbid"``); ScenarioError naming table and key."""
    data = check_mapping(table, data)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        parts = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            if err["type"] == "extra_forbidden":
                parts.append(unknown_key_message(table, key, model.model_fields)[len(table) + 3 :])
            else:
                value = err.get("input")
                shown = "" if isinstance(value, dict) else f" = {value!r}"
                field = model.model_fields.get(str(err["loc"][0])) if err["loc"] else None
                parts.append(f"{key}{shown}: {with_range(err['msg'], err['type'], field)}")
        raise ScenarioError(f"[{table}] " + "; ".join(parts)) from exc
