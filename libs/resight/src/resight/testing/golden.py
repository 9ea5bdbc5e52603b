"""Canonical instances of every resight message, behind the committed golden files.

:func:`canonical` fills EVERY field of a message deterministically (scalars from a CRC of the field's
full name, enums with their highest value, nested messages recursively, repeated fields and maps
with two entries, one member per real ``oneof``), so the golden bytes pin every field number and
wire type. ``tests/contract/test_golden.py`` checks them against ``tests/contract/golden/*.bin``.

After an intended schema change (a field or message appended), regenerate and commit the files::

    .venv/bin/python -m resight.testing.golden --regen            # writes tests/contract/golden/
"""

from __future__ import annotations

import argparse
import sys
import zlib
from pathlib import Path
from typing import Any

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from resight.bus import codec

DEFAULT_DIR = Path("tests/contract/golden")
_PACKAGE = "resight.v1."
_MAX_DEPTH = 4


def golden_name(full_name: str) -> str:
    """File name of a message's golden bytes: ``resight.v1.RgbdFrame`` → ``RgbdFrame.bin``."""
    return full_name.removeprefix(_PACKAGE) + ".bin"


def _seed(path: str, field: Any, index: int) -> int:
    return zlib.crc32(f"{path}.{field.name}#{index}".encode())


def _scalar(field: Any, seed: int) -> Any:
    t = field.type
    if t in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return (seed % 10000) / 64.0 + 0.5  # exact in float32 too
    if t in (FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SFIXED32):
        return (seed % 2000) - 1000 or 7
    if t in (FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_SINT64, FieldDescriptor.TYPE_SFIXED64):
        return seed * 1_000_003 - 2_000_000_000_000
    if t in (FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_FIXED32):
        return seed % 100_000 + 1
    if t in (FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_FIXED64):
        return seed * 1_000_003 + 1
    if t == FieldDescriptor.TYPE_BOOL:
        return True
    if t == FieldDescriptor.TYPE_STRING:
        return f"{field.name}-{seed % 997}"
    if t == FieldDescriptor.TYPE_BYTES:
        return bytes((seed + 37 * i) % 256 for i in range(8))
    if t == FieldDescriptor.TYPE_ENUM:
        assert field.enum_type is not None
        return max(v.number for v in field.enum_type.values)
    raise TypeError(f"no canonical value for field type {t} ({field.full_name})")


def _is_map(field: Any) -> bool:
    mt = field.message_type
    return bool(mt is not None and mt.GetOptions().map_entry)


def _skip_for_oneof(field: Any) -> bool:
    """Only the first member of a real oneof is set (setting another would clear it)."""
    oneof = field.containing_oneof
    if oneof is None or len(oneof.fields) == 1:  # none, or a proto3 `optional`'s synthetic oneof
        return False
    return bool(oneof.fields[0].number != field.number)


def fill(msg: Message, depth: int = 0, path: str = "") -> Message:
    """Set every field of ``msg``; ``path`` (the field path from the root) makes the values of
    two fields of the same type differ, so swapped field numbers change the bytes."""
    desc: Any = msg.DESCRIPTOR
    path = path or desc.full_name
    for field in desc.fields:
        if _skip_for_oneof(field):
            continue
        is_repeated = bool(field.is_repeated)
        if _is_map(field):
            container = getattr(msg, field.name)
            entry = field.message_type.fields_by_name
            key_f, val_f = entry["key"], entry["value"]
            for i in range(2):
                k = _scalar(key_f, _seed(path, field, i))
                if val_f.type == FieldDescriptor.TYPE_MESSAGE:
                    if depth < _MAX_DEPTH:
                        fill(container[k], depth + 1, f"{path}.{field.name}[{i}]")
                else:
                    container[k] = _scalar(val_f, _seed(path, field, 10 + i))
        elif field.type == FieldDescriptor.TYPE_MESSAGE:
            if depth >= _MAX_DEPTH:
                continue
            if is_repeated:
                for i in range(2):
                    fill(getattr(msg, field.name).add(), depth + 1, f"{path}.{field.name}[{i}]")
            else:
                fill(getattr(msg, field.name), depth + 1, f"{path}.{field.name}")
                if not msg.HasField(field.name):  # an empty nested message: mark it present
                    getattr(msg, field.name).SetInParent()
        elif is_repeated:
            getattr(msg, field.name).extend(_scalar(field, _seed(path, field, i)) for i in range(2))
        else:
            setattr(msg, field.name, _scalar(field, _seed(path, field, 0)))
    return msg


def canonical(cls: type[Message]) -> Message:
    """The deterministic, fully filled instance of ``cls``."""
    return fill(cls())


def canonical_bytes(cls: type[Message]) -> bytes:
    return canonical(cls).SerializeToString(deterministic=True)


def regenerate(directory: Path) -> list[Path]:
    """Write every message's golden file; remove files of messages that no longer exist."""
    directory.mkdir(parents=True, exist_ok=True)
    classes = codec.all_message_classes()
    written = []
    wanted = {golden_name(n) for n in classes}
    for name, cls in sorted(classes.items()):
        path = directory / golden_name(name)
        path.write_bytes(canonical_bytes(cls))
        written.append(path)
    for stale in directory.glob("*.bin"):
        if stale.name not in wanted:
            stale.unlink()
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m resight.testing.golden", description=__doc__)
    parser.add_argument("--regen", action="store_true", help="write the golden files")
    parser.add_argument("--dir", type=Path, default=DEFAULT_DIR, help=f"where (default {DEFAULT_DIR})")
    args = parser.parse_args(argv)
    if not args.regen:
        parser.print_help()
        return 2
    written = regenerate(args.dir)
    sys.stdout.write(f"wrote {len(written)} golden files into {args.dir}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
