"""Typed settings: YAML parsed once, at the edge, into frozen dataclasses.

Every settings dataclass field carries its documentation and its valid range in
``field(metadata=...)`` (see :func:`setting`). :func:`from_mapping` walks a parsed
YAML mapping into such a dataclass and stops at the first bad key with a
:class:`ConfigError` naming the file, the dotted key path and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type, or out of range."""

    def __init__(self, source: str, key_path: str, message: str) -> None:
        self.source = source
        self.key_path = key_path
        super().__init__(f"{source}: {key_path or '<root>'}: {message}")


def mapping_from_assignments(items: typing.Sequence[str], source: str = "--set") -> dict:
    """Command-line KEY=VALUE items (dotted keys, YAML values) as a nested mapping, for
    from_mapping or a config file; ConfigError names an item without '='."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(source, "", f"expects KEY=VALUE, got {item!r}")
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = yaml.safe_load(value)
    return out


def setting(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
            length: int | None = None) -> Any:
    """A dataclass field with its documentation and valid range [lo, hi]."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "length": length}
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        factory = (lambda d=default: type(d)(d)) if isinstance(default, (list, dict)) \
            else (lambda d=default: dataclasses.replace(d))
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} {_type_name(args[0])}"
    if tp is type(None):
        return "null"
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, source: str, path: str, meta: dict) -> Any:
    """Check ``value`` against type ``tp`` and the field's range; return the typed value."""
    origin = get_origin(tp)
    bad = ConfigError(source, path, f"expected {_type_name(tp)}, got {value!r}")
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, source, path, meta)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise bad
    if origin is Literal:
        if value not in get_args(tp):
            raise bad
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad
        return from_mapping(tp, value, source=source, path=path)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
            if meta.get("length") is not None and len(value) != meta["length"]:
                raise ConfigError(source, path, f"expected {meta['length']} items, got {len(value)}")
        else:
            if len(value) != len(args):
                raise ConfigError(source, path, f"expected {_type_name(tp)}, got {len(value)} items")
            item_types = list(args)
        return tuple(_convert(t, v, source, f"{path}[{i}]", meta)
                     for i, (t, v) in enumerate(zip(item_types, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        out: Any = value
    elif tp is float:
        if isinstance(value, str):        # YAML 1.1 reads 1e3 (no dot) as a string
            try:
                value = float(value.strip())
            except ValueError:
                raise bad from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        try:
            out = float(value)
        except OverflowError:
            raise ConfigError(source, path, f"expected {_type_name(tp)}, got an integer of "
                                            f"{len(str(value))} digits") from None
        if not math.isfinite(out):
            raise ConfigError(source, path, f"expected a finite number, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    else:  # pragma: no cover - a schema bug, not a user error
        raise TypeError(f"unsupported settings type {tp!r} at {path}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and out < lo) or (hi is not None and out > hi):
        raise ConfigError(source, path, f"expected a value in [{lo}, {hi}], got {value!r}")
    return out


def from_mapping(cls: type[T], data: dict, *, source: str = "<config>", path: str = "") -> T:
    """Build settings dataclass ``cls`` from a mapping; missing keys keep their defaults."""
    if not isinstance(data, dict):
        raise ConfigError(source, path, f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        key_path = f"{path}.{key}" if path else str(key)
        if key not in fields:
            raise ConfigError(source, key_path,
                              f"unknown key (expected one of: {', '.join(sorted(fields))})")
        kwargs[key] = _convert(hints[key], value, source, key_path, dict(fields[key].metadata))
    try:
        obj = cls(**kwargs)
    except ValueError as exc:  # cross-field checks in __post_init__
        raise ConfigError(source, path, str(exc)) from exc
    return obj


def load_yaml(cls: type[T], path: str | Path) -> T:
    """Read a YAML file into settings dataclass ``cls`` (an empty file gives the defaults)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "", f"not UTF-8 text (byte {exc.start})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "", f"not valid YAML: {exc}") from exc
    except RecursionError:
        raise ConfigError(str(path), "", "nested too deeply") from None
    return from_mapping(cls, data or {}, source=str(path))


def documented_keys(cls: type) -> list[tuple[str, str]]:
    """Every leaf key path of ``cls`` with its doc string, depth first."""
    out: list[tuple[str, str]] = []

    def walk(c: type, prefix: str) -> None:
        h = typing.get_type_hints(c)
        for f in dataclasses.fields(c):
            key = f"{prefix}{f.name}"
            tp = h[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, key + ".")
            else:
                out.append((key, f.metadata.get("doc", "")))

    walk(cls, "")
    return out


def render_yaml(obj: Any, header: str = "") -> str:
    """A settings object as YAML with each key's documentation as a comment above it."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def scalar(v: Any) -> str:
        if isinstance(v, tuple):
            return "[" + ", ".join(scalar(i) for i in v) + "]"
        return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()

    def walk(o: Any, indent: str) -> None:
        for f in dataclasses.fields(o):
            value = getattr(o, f.name)
            doc = f.metadata.get("doc", "")
            lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
            rng = f" [{lo} .. {hi}]" if lo is not None or hi is not None else ""
            if dataclasses.is_dataclass(value):
                lines.append("")
                lines.append(f"{indent}# {doc}")
                lines.append(f"{indent}{f.name}:")
                walk(value, indent + "  ")
            else:
                lines.append(f"{indent}# {doc}{rng}")
                lines.append(f"{indent}{f.name}: {scalar(value)}")

    if lines:
        lines.append("")
    walk(obj, "")
    return "\n".join(lines).replace("\n\n\n", "\n\n").lstrip("\n") + "\n"
