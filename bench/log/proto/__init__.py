"""Protobuf messages of the run log, built from ``rsins_log.proto`` at import time.

Why no generated ``*_pb2.py`` and no ``protoc``: the .proto file stays the one
source of truth, nothing generated can go stale, and the only dependency is the
``protobuf`` runtime (grpcio-tools would add grpcio, a newer setuptools and a
protobuf version range of its own). The file uses a small proto3 subset —
top-level ``message`` and ``enum`` blocks with scalar, enum and ``repeated``
fields — that this module reads into a ``FileDescriptorProto``; anything outside
the subset is refused with the line it is on, rather than half-understood.
The descriptor pool then validates names, numbers and types like protoc would.

Exports the message classes (``CanFrameBatch``, ``SerialChunk``, ``ImuBlock``,
``TableStatusBatch``, ``TableState``, ``NavSolutionBatch``), ``FILE_DESCRIPTOR`` and
``file_descriptor_proto()``.
"""
from __future__ import annotations

import re
from importlib import resources

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PROTO_FILE_NAME = "rsins_log.proto"

_F = descriptor_pb2.FieldDescriptorProto
_SCALAR_TYPES = {
    "double": _F.TYPE_DOUBLE, "float": _F.TYPE_FLOAT,
    "int32": _F.TYPE_INT32, "int64": _F.TYPE_INT64,
    "uint32": _F.TYPE_UINT32, "uint64": _F.TYPE_UINT64,
    "sint32": _F.TYPE_SINT32, "sint64": _F.TYPE_SINT64,
    "fixed32": _F.TYPE_FIXED32, "fixed64": _F.TYPE_FIXED64,
    "sfixed32": _F.TYPE_SFIXED32, "sfixed64": _F.TYPE_SFIXED64,
    "bool": _F.TYPE_BOOL, "string": _F.TYPE_STRING, "bytes": _F.TYPE_BYTES,
}
_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_FIELD_RE = re.compile(rf"^(repeated\s+)?({_IDENT}(?:\.{_IDENT})*)\s+({_IDENT})\s*=\s*(\d+)$")
_ENUM_VALUE_RE = re.compile(rf"^({_IDENT})\s*=\s*(-?\d+)$")
_BLOCK_RE = re.compile(rf"\b(message|enum)\s+({_IDENT})\s*\{{([^{{}}]*)\}}", re.S)


class ProtoSubsetError(ValueError):
    """The .proto text uses something outside the subset this module reads."""


def _strip_comments(text: str) -> str:
    # Keep newlines so error messages can name the line.
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _line_of(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def parse_proto(text: str, file_name: str) -> descriptor_pb2.FileDescriptorProto:
    """Read the proto3 subset into a FileDescriptorProto (see the module doc)."""
    code = _strip_comments(text)
    fdp = descriptor_pb2.FileDescriptorProto(name=file_name, syntax="proto3")
    blocks = list(_BLOCK_RE.finditer(code))
    enum_names = {b.group(2) for b in blocks if b.group(1) == "enum"}
    message_names = {b.group(2) for b in blocks if b.group(1) == "message"}

    # Outside blocks only `syntax` and `package` statements may appear.
    rest = _BLOCK_RE.sub(lambda m: "\n" * m.group(0).count("\n"), code)
    for match in re.finditer(r"[^;]*;|[^;]*\S[^;]*$", rest):
        statement = match.group(0).strip().rstrip(";").strip()
        if not statement:
            continue
        if m := re.fullmatch(r'syntax\s*=\s*"(\w+)"', statement):
            if m.group(1) != "proto3":
                raise ProtoSubsetError(f"{file_name}: only proto3 is supported, got {m.group(1)}")
        elif m := re.fullmatch(rf"package\s+({_IDENT}(?:\.{_IDENT})*)", statement):
            fdp.package = m.group(1)
        else:
            line = _line_of(code, match.start() + len(match.group(0)) - len(match.group(0).lstrip()))
            raise ProtoSubsetError(f"{file_name}:{line}: not in the supported proto subset: {statement!r}")

    qualify = (lambda name: f".{fdp.package}.{name}") if fdp.package else (lambda name: f".{name}")
    for block in blocks:
        kind, name, body = block.groups()
        body_offset = block.start(3)
        statements = [(m.group(0), body_offset + m.start()) for m in re.finditer(r"[^;]+", body)]
        if body.strip() and not body.strip().endswith(";"):
            raise ProtoSubsetError(f"{file_name}:{_line_of(code, block.end())}: missing ';' in {name}")
        if kind == "enum":
            enum = fdp.enum_type.add(name=name)
            for statement, offset in statements:
                if not statement.strip():
                    continue
                m = _ENUM_VALUE_RE.match(statement.strip())
                if not m:
                    raise ProtoSubsetError(
                        f"{file_name}:{_line_of(code, offset)}: bad enum value {statement.strip()!r}")
                enum.value.add(name=m.group(1), number=int(m.group(2)))
            continue
        message = fdp.message_type.add(name=name)
        for statement, offset in statements:
            if not statement.strip():
                continue
            m = _FIELD_RE.match(statement.strip())
            if not m:
                raise ProtoSubsetError(
                    f"{file_name}:{_line_of(code, offset)}: bad field {statement.strip()!r}")
            repeated, type_name, field_name, number = m.groups()
            field = message.field.add(
                name=field_name, number=int(number),
                label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
            if type_name in _SCALAR_TYPES:
                field.type = _SCALAR_TYPES[type_name]
            elif type_name in enum_names:
                field.type, field.type_name = _F.TYPE_ENUM, qualify(type_name)
            elif type_name in message_names:
                field.type, field.type_name = _F.TYPE_MESSAGE, qualify(type_name)
            else:
                raise ProtoSubsetError(
                    f"{file_name}:{_line_of(code, offset)}: unknown type {type_name!r} "
                    "(imports are not supported)")
    return fdp


def file_descriptor_proto() -> descriptor_pb2.FileDescriptorProto:
    """The parsed ``rsins_log.proto`` (a fresh copy)."""
    text = resources.files(__package__).joinpath(PROTO_FILE_NAME).read_text(encoding="utf-8")
    return parse_proto(text, PROTO_FILE_NAME)


# A private pool: importing this twice (or another module defining rsins.*) cannot clash
# with the default pool.
_POOL = descriptor_pool.DescriptorPool()
FILE_DESCRIPTOR = _POOL.Add(file_descriptor_proto())
_CLASSES = message_factory.GetMessageClassesForFiles([PROTO_FILE_NAME], _POOL)


def _message_class(name: str):
    return _CLASSES[f"{FILE_DESCRIPTOR.package}.{name}"]


CanFrameBatch = _message_class("CanFrameBatch")
SerialChunk = _message_class("SerialChunk")
ImuBlock = _message_class("ImuBlock")
TableStatusBatch = _message_class("TableStatusBatch")
TableState = _message_class("TableState")
NavSolutionBatch = _message_class("NavSolutionBatch")

__all__ = [
    "CanFrameBatch", "SerialChunk", "ImuBlock", "TableStatusBatch", "TableState", "NavSolutionBatch",
    "FILE_DESCRIPTOR", "PROTO_FILE_NAME", "ProtoSubsetError", "file_descriptor_proto", "parse_proto",
]
