"""YAML configs mapped one-to-one onto dataclasses, validated with errors that name the key and file.

A config file is a nested mapping whose sections are the constructor arguments of the objects it
builds (``VoteNetConfig``, ``TrainConfig``, ...). ``from_dict`` checks every key against the
dataclass fields (an unknown or mistyped key is an error naming it, the file and the closest
allowed key), converts values to the annotated types, and lets the dataclass's own
``__post_init__`` validate ranges. ``key=value`` overrides (dotted keys, YAML values) are applied to
the raw mapping before validation, so they are checked the same way.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

import yaml


class ConfigError(ValueError):
    """A config problem, with the file and the dotted key it is about."""


MAX_DEPTH = 32  # nesting of config mappings / lists (the shipped configs use 5)


class _ConfigLoader(yaml.SafeLoader):
    """yaml.SafeLoader for configs: no aliases (a few hundred bytes of nested aliases expand to
    gigabytes: a "billion laughs" file hung `eon eval` for a minute), no duplicate keys (the
    first ``train:`` section was dropped silently), nesting capped at `MAX_DEPTH` (20,000
    brackets were a RecursionError), and YAML 1.2's scalars instead of 1.1's (``1e-4`` is a
    float, ``010`` is ten not eight, ``yes``/``on`` are strings, not true)."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, f"YAML aliases (*{event.anchor}) are not allowed in an "
                                              "EON config; write the value out", event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_DEPTH} levels deep",
                                                  self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (str, int, float, bool)) and key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {quoted(key)} appears twice (first on line {seen[key] + 1}); "
                    "merge the two into one", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def _yaml_1_2_scalars(loader: type) -> None:
    """Replace the loader's bool / int / float resolvers with YAML 1.2 core schema ones."""
    import re

    loader.yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers
                if tag not in ("tag:yaml.org,2002:bool", "tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    rules = [
        ("tag:yaml.org,2002:bool", r"^(?:true|True|TRUE|false|False|FALSE)$", "tTfF"),
        ("tag:yaml.org,2002:int", r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$", "-+0123456789"),
        ("tag:yaml.org,2002:float",
         r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$",
         "-+.0123456789"),
    ]
    for tag, pattern, first in rules:
        loader.add_implicit_resolver(tag, re.compile(pattern), list(first))


_yaml_1_2_scalars(_ConfigLoader)


def _construct_int(loader, node):
    text = loader.construct_scalar(node)
    if text.startswith(("0o", "0x")):
        return int(text, 0)
    return int(text, 10)  # leading zeros are decimal


_ConfigLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)


def parse_yaml(text: str):
    """Parse config YAML (`_ConfigLoader`: safe types, YAML 1.2 scalars, no aliases or duplicate keys)."""
    return yaml.load(text, Loader=_ConfigLoader)  # noqa: S506 - a SafeLoader subclass


def yaml_problem(err: yaml.YAMLError) -> str:
    """One line for a YAML error: what, and where (line and column, counted from 1)."""
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    what = getattr(err, "problem", None) or str(err).splitlines()[0]
    context = getattr(err, "context", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{what}{f' ({context})' if context else ''}{where}"


def quoted(value, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters, for error messages about any user value."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = parse_yaml(path.read_text(encoding="utf-8-sig"))  # utf-8-sig: a BOM is not content
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a YAML text file (byte {err.start} is 0x{err.object[err.start]:02x}, not UTF-8)") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {yaml_problem(err)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    return data


def apply_overrides(data: dict, overrides: list[str], source: str = "command line") -> dict:
    """Return a copy of ``data`` with ``a.b.c=value`` overrides applied (values parsed as YAML)."""
    data = _deep_copy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: override {quoted(item)} is not of the form key=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"{source}: override {quoted(item)} has an empty key")
        if len(parts) > MAX_DEPTH:
            raise ConfigError(f"{source}: override {quoted(item)}: a key of {len(parts)} levels (configs have "
                              f"at most {MAX_DEPTH})")
        try:
            value = parse_yaml(raw) if raw.strip() else None
        except yaml.YAMLError as err:
            raise ConfigError(f"{source}: override {quoted(item)}: value is not valid YAML: {yaml_problem(err)}") from None
        node = data
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{source}: override {item!r}: {part!r} is not a section")
            node = child
        if isinstance(node.get(parts[-1]), dict) and not isinstance(value, dict):
            raise ConfigError(f"{source}: override {quoted(item)}: {key.strip()!r} is a section, not a value; "
                              f"set its keys ({key.strip()}.NAME=VALUE)")
        node[parts[-1]] = value
    return data


def from_dict(cls: type, data: Any, source: str, prefix: str = ""):
    """Build dataclass ``cls`` from a mapping, validating keys and types; errors name ``source``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'config'} must be a mapping, got {quoted(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            close = difflib.get_close_matches(str(key), fields, n=1)
            hint = f"; did you mean '{prefix}{close[0]}'?" if close else ""
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}'{hint} (allowed: {', '.join(sorted(fields))})"
            )
        kwargs[key] = _convert(hints[key], value, source, f"{prefix}{key}")
    missing = [
        name
        for name, f in fields.items()
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{source}: missing required key(s): {', '.join(prefix + m for m in missing)}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as err:
        if isinstance(err, ConfigError):
            raise
        where = prefix.rstrip(".") or cls.__name__
        raise ConfigError(f"{source}: {where}: {err}") from None


def to_dict(obj) -> Any:
    """A dataclass (tree) as plain YAML/JSON-serialisable data."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def flatten(tree: dict, sep: str = ".") -> dict[str, Any]:
    """The leaves of a nested mapping by their joined keys: ``{"train": {"lr": 1e-3}}`` ->
    ``{"train.lr": 1e-3}`` (lists are leaves)."""
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update({f"{key}{sep}{inner}": leaf for inner, leaf in flatten(value, sep).items()})
        else:
            flat[str(key)] = value
    return flat


def _convert(tp, value, source: str, key: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    bad = ConfigError(f"{source}: '{key}' must be {_describe(tp)}, got {quoted(value)}")
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, source, key)
            except ConfigError:
                pass
        raise bad
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{source}: '{key}' must be one of {', '.join(map(repr, args))}, got {quoted(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value if value is not None else {}, source, key + ".")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise bad
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{source}: '{key}' must have {len(args)} entries, got {len(value)}")
            items = [_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value))]
        else:
            item_type = args[0] if args else Any
            items = [_convert(item_type, v, source, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        return dict(value)
    if tp in (bool, int, float, str):
        accepted = (int, float) if tp is float else tp
        # bool is a subclass of int: true/false is not a number here
        if not isinstance(value, accepted) or (isinstance(value, bool) and tp is not bool):
            raise bad
        return float(value) if tp is float else value
    return value


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        return "a list"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _deep_copy(data):
    if isinstance(data, dict):
        return {k: _deep_copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_deep_copy(v) for v in data]
    return data
