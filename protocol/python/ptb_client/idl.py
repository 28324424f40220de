"""The wire layouts, read from the protocol's IDL (``protocol/idl/ptb.idl``) when imported.

Every payload is the encapsulation header ``00 01 00 00`` (CDR little endian) followed by one
``@final`` struct of the IDL as plain CDR (XCDR1): members in declaration order, each primitive
aligned to its own size counted from the first byte after the header. Nothing here names an
offset: they come from the IDL, so they cannot drift from the Rust crate (whose tests check the
same IDL).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple

IDL_PATH = Path(__file__).with_name("ptb.idl")

#: IDL primitive -> (struct format, size in bytes).
PRIMITIVES: Dict[str, Tuple[str, int]] = {
    "boolean": ("?", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "uint16": ("H", 2),
    "uint32": ("I", 4),
    "uint64": ("Q", 8),
    "double": ("d", 8),
}


@dataclass(frozen=True)
class Field:
    """One primitive member, flattened: ``header.sequence_number``, ``rtt_us.p99``."""

    path: Tuple[str, ...]
    kind: str
    offset: int


@dataclass(frozen=True)
class Layout:
    """A struct's flattened primitive members, its size and a ``struct.Struct`` for the body."""

    name: str
    fields: Tuple[Field, ...]
    size: int
    body: struct.Struct


def _strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", text)


def parse(text: str) -> Tuple[Dict[str, Layout], Dict[str, Dict[str, int]]]:
    """The layouts of every struct and the constants of every module in IDL ``text``."""
    text = _strip_comments(text)
    constants: Dict[str, Dict[str, int]] = {}
    for module, body in re.findall(r"module\s+(\w+)\s*\{([^{}]*)\}", text):
        values = re.findall(r"const\s+\w+\s+(\w+)\s*=\s*(\d+)\s*;", body)
        if values:
            constants[module] = {name: int(value) for name, value in values}
    members: Dict[str, List[Tuple[str, str]]] = {}
    for name, body in re.findall(r"struct\s+(\w+)\s*\{([^{}]*)\}", text):
        members[name] = re.findall(r"(\w+)\s+(\w+)\s*;", body)
    layouts: Dict[str, Layout] = {}

    def flatten(name: str, base: int, prefix: Tuple[str, ...]) -> Tuple[List[Field], int, int]:
        fields: List[Field] = []
        offset = 0
        align_max = 1
        for kind, member in members[name]:
            if kind in PRIMITIVES:
                size = PRIMITIVES[kind][1]
                offset = (offset + size - 1) // size * size
                fields.append(Field(prefix + (member,), kind, base + offset))
                offset += size
                align_max = max(align_max, size)
            elif kind in members:
                # A nested struct is aligned to its largest member.
                _, _, align = flatten(kind, 0, ())
                offset = (offset + align - 1) // align * align
                inner, size, align = flatten(kind, base + offset, prefix + (member,))
                fields.extend(inner)
                offset += size
                align_max = max(align_max, align)
            else:
                raise ValueError(f"{name}.{member}: unknown IDL type `{kind}`")
        return fields, offset, align_max

    for name in members:
        fields, size, _ = flatten(name, 0, ())
        fmt = "<"
        at = 0
        for f in fields:
            if f.offset > at:
                fmt += f"{f.offset - at}x"
            fmt += PRIMITIVES[f.kind][0]
            at = f.offset + PRIMITIVES[f.kind][1]
        # Trailing padding: the body is a whole number of its alignment (8 with any uint64).
        layouts[name] = Layout(name, tuple(fields), size, struct.Struct(fmt))
    return layouts, constants


LAYOUTS, CONSTANTS = parse(IDL_PATH.read_text())
