"""Protobuf codec: every payload is tagged ``application/protobuf;<full message name>``.

Decoding checks the tag against the expected type and raises :class:`DecodeError` naming the
problem; callers log one warning per key and drop the sample, never crash.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import TypeVar

import zenoh
from google.protobuf.message import DecodeError as _PbDecodeError
from google.protobuf.message import Message

import resight.v1

PROTOBUF = "application/protobuf"

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """A payload that cannot be turned into the expected message. The text up to its first colon is the
    kind of problem (not tagged, schema mismatch, malformed), the same for every payload of that kind, so
    that a subscriber warns once per key and kind."""


def schema_name(msg_type: type[Message] | Message) -> str:
    return str(msg_type.DESCRIPTOR.full_name)


def encoding_for(msg_type: type[Message] | Message) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema_name(msg_type))


def encoding_text(msg_type: type[Message] | Message) -> str:
    return f"{PROTOBUF};{schema_name(msg_type)}"


def encode(msg: Message) -> tuple[bytes, zenoh.Encoding]:
    return msg.SerializeToString(deterministic=True), encoding_for(msg)


def schema_of(encoding: object) -> str | None:
    """The message name carried by an encoding, or None when it is not a protobuf encoding."""
    text = str(encoding) if encoding is not None else ""
    mime, _, schema = text.partition(";")
    if mime != PROTOBUF:  # "application/protobufx;…" is not the tag
        return None
    return schema or None


def decode(payload: bytes, encoding: object, expected: type[M]) -> M:
    """Parse ``payload`` as ``expected``, refusing a payload tagged with another schema."""
    schema = schema_of(encoding)
    want = schema_name(expected)
    if schema is None:
        raise DecodeError(f"payload not tagged {PROTOBUF};{want}: its encoding is {str(encoding)!r}")
    if schema != want:
        raise DecodeError(f"schema mismatch: got {schema}, expected {want}")
    msg = expected()
    try:
        msg.ParseFromString(payload)
    except _PbDecodeError as exc:
        raise DecodeError(f"malformed {want} payload: {len(payload)} bytes: {exc}") from exc
    return msg


def decode_any(payload: bytes, encoding: object) -> Message:
    """Parse a payload as whatever registered resight / Foxglove message its tag names."""
    schema = schema_of(encoding)
    if schema is None:
        raise DecodeError(f"payload is not protobuf-tagged (encoding {str(encoding)!r})")
    cls = message_class(schema)
    return decode(payload, encoding, cls)


_REGISTRY: dict[str, type[Message]] = {}


def _load_registry() -> None:
    if _REGISTRY:
        return
    for info in pkgutil.iter_modules(resight.v1.__path__):
        if not info.name.endswith("_pb2"):
            continue
        module = importlib.import_module(f"resight.v1.{info.name}")
        for desc in module.DESCRIPTOR.message_types_by_name.values():
            _REGISTRY[desc.full_name] = getattr(module, desc.name)
            for nested in desc.nested_types:
                _REGISTRY[nested.full_name] = getattr(getattr(module, desc.name), nested.name)


def message_class(full_name: str) -> type[Message]:
    """The generated class for a resight.v1 message name."""
    _load_registry()
    try:
        return _REGISTRY[full_name]
    except KeyError:
        raise DecodeError(f"unknown schema {full_name!r}") from None


def all_message_classes() -> dict[str, type[Message]]:
    _load_registry()
    return dict(_REGISTRY)
