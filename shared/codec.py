"""Wire encoding of the payload models: MessagePack arrays, fields by position.

A payload is ``[SCHEMA_ID, field1, field2, ...]`` (nested models are arrays
too). Positional arrays avoid sending field names on every tick (a UavState is
about 190 bytes instead of about 560 as JSON) and decode without a dict per
field; `benchmarks/bench_codec.py` measures this against pydantic's JSON. Every
decode validates with pydantic, so a malformed payload raises ``DecodeError``
naming the model and the cause.
"""

from __future__ import annotations

from enum import Enum
import types
from typing import Any, TypeVar, Union, get_args, get_origin

import msgpack
from pydantic import BaseModel, ValidationError

from shared.messages import Message

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A payload that does not decode into the expected model."""


def _nested_model(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """('one', Model) for a model field, ('many', Model) for a tuple/list of models."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "one", annotation
    origin = get_origin(annotation)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            return "opt", args[0]
    if origin in (tuple, list):
        args = [a for a in get_args(annotation) if a is not Ellipsis]
        if len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            return "many", args[0]
    return None


_PLANS: dict[type, list[tuple[str, tuple[str, type[BaseModel]] | None]]] = {}


def _plan(cls: type[BaseModel]) -> list[tuple[str, tuple[str, type[BaseModel]] | None]]:
    plan = _PLANS.get(cls)
    if plan is None:
        plan = [(name, _nested_model(f.annotation)) for name, f in cls.model_fields.items()]
        _PLANS[cls] = plan
    return plan


def _is_flat(cls: type[BaseModel]) -> bool:
    return all(nested is None for _, nested in _plan(cls))


_FLAT: dict[type, tuple[str, ...] | None] = {}


def _flat_names(cls: type[BaseModel]) -> tuple[str, ...] | None:
    try:
        return _FLAT[cls]
    except KeyError:
        names = tuple(cls.model_fields) if _is_flat(cls) else None
        _FLAT[cls] = names
        return names


def _to_list(msg: BaseModel) -> list[Any]:
    if _flat_names(type(msg)) is not None:
        # pydantic keeps field values in __dict__ in declaration order;
        # str-valued enums pack as their string.
        return list(msg.__dict__.values())
    out: list[Any] = []
    for name, nested in _plan(type(msg)):
        v = getattr(msg, name)
        if nested is None:
            if isinstance(v, Enum):
                v = v.value
        elif nested[0] == "one" or (nested[0] == "opt" and v is not None):
            v = _to_list(v)
        elif nested[0] == "opt":
            pass
        else:
            v = [_to_list(x) for x in v]
        out.append(v)
    return out


def _to_dict(cls: type[BaseModel], values: list[Any]) -> dict[str, Any]:
    flat = _flat_names(cls)
    if flat is not None and isinstance(values, list) and len(values) == len(flat):
        return dict(zip(flat, values))
    plan = _plan(cls)
    if not isinstance(values, list) or len(values) != len(plan):
        raise DecodeError(
            f"{cls.__name__}: expected an array of {len(plan)} fields, got "
            f"{len(values) if isinstance(values, list) else type(values).__name__}"
        )
    d: dict[str, Any] = {}
    for (name, nested), v in zip(plan, values):
        if nested is not None:
            if nested[0] == "one" or (nested[0] == "opt" and v is not None):
                v = _to_dict(nested[1], v)
            elif nested[0] == "opt":
                pass
            else:
                if not isinstance(v, list):
                    raise DecodeError(f"{cls.__name__}.{name}: expected an array")
                v = [_to_dict(nested[1], x) for x in v]
        d[name] = v
    return d


def encode(msg: Message) -> bytes:
    """Bytes for one payload."""
    return msgpack.packb([type(msg).SCHEMA_ID, *_to_list(msg)], use_bin_type=True)


def encode_fields(cls: type[Message], fields: list[Any]) -> bytes:
    """Bytes for a payload given as its positional field list (a producer's hot path).

    The receiver validates as for any payload; tests check that a producer's
    fields decode to the model it stands for.
    """
    return msgpack.packb([cls.SCHEMA_ID, *fields], use_bin_type=True)


def decode(cls: type[M], data: bytes | bytearray | memoryview) -> M:
    """Validated model from bytes; DecodeError names the model and the problem."""
    return from_fields(cls, unpack(cls, data))


def unpack(cls: type[M], data: bytes | bytearray | memoryview) -> list[Any]:
    """The positional field list of a payload, schema id checked, fields not yet validated.

    For a consumer that needs one part of a large message (an agent's own entry
    of UavStates): validate that part with :func:`from_fields`.
    """
    try:
        arr = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(f"{cls.__name__}: not MessagePack ({type(exc).__name__}: {exc})") from None
    if not isinstance(arr, list) or not arr:
        raise DecodeError(f"{cls.__name__}: payload is not a non-empty array")
    if arr[0] != cls.SCHEMA_ID:
        raise DecodeError(f"{cls.__name__}: schema id {arr[0]!r}, expected {cls.SCHEMA_ID}")
    fields = arr[1:]
    n = len(_plan(cls))  # (cls.model_fields is a descriptor that costs microseconds per read)
    if len(fields) != n:
        raise DecodeError(f"{cls.__name__}: expected an array of {n} fields, got {len(fields)}")
    return fields


def from_fields(cls: type[M], fields: Any) -> M:
    """Validated model from its positional field list."""
    try:
        return cls.model_validate(_to_dict(cls, fields))
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise DecodeError(f"{cls.__name__}.{loc}: {first['msg']}") from None
