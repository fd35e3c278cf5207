"""Dataclasses from layers of YAML files, mappings and `a.b=value` overrides, with one-line errors.

`build(cls, *sources)` starts from the dataclass's defaults, merges each source over the last
and instantiates the result, so every `__post_init__` check runs. Experiment configs (presets,
saved runs), rig files and their device sections all load through it.

Why OmegaConf rather than draccus: the job is stacking layers (size, base preset, variant, saved
run, command-line overrides) onto dataclasses. OmegaConf's structured configs do exactly that:
they merge YAML and dotted overrides onto a dataclass schema, convert and check every value
against its type hint, and keep every dataclass node closed to unknown keys (struct mode), with
the full key path in each error. draccus builds one config from argparse-style flags and a
config file; our commands already parse their flags with argparse, and presets stacked on each
other and on saved runs would still be ours to write.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException

from gelfusion.errors import ConfigError


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


class Source(typing.NamedTuple):
    """One layer merged by `build`: where it came from (for errors) and its values."""

    where: str  # a file path, "override 'a.b=c'", ...; "" for built-in layers
    values: Any  # a mapping or DictConfig
    key: str = ""  # the dotted field an override sets


def _type_name(hint: Any) -> str:
    """How a field's type reads in an error: 'a number', 'a list of 2 integers or null', ..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is dict or dataclasses.is_dataclass(hint):
        return "a mapping of fields"
    if origin is tuple:
        n = "" if len(args) == 2 and args[1] is Ellipsis else f"{len(args)} "
        return f"a list of {n}{_type_name(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if args:  # a union, perhaps with None
        names = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(names + (["null"] if type(None) in args else []))
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _hint_at(cls: type, dotted: str) -> Any:
    """The type hint of the field at a dotted path below dataclass `cls` (None if there is none)."""
    hint: Any = cls
    for name in dotted.split("."):
        if typing.get_origin(hint) is dict:  # a mapping's entry: its value type
            hint = typing.get_args(hint)[1]
            continue
        if not dataclasses.is_dataclass(hint) or name not in typing.get_type_hints(hint):
            return None
        hint = typing.get_type_hints(hint)[name]
    return hint


def _locate(cls: type, values: Any, prefix: str = "") -> str:
    """The dotted key of the first entry of `values` that fails to merge into `cls` on its own
    (OmegaConf does not name the key of a bad list element)."""
    for name, value in values.items():
        key = f"{prefix}{name}"
        if dataclasses.is_dataclass(_hint_at(cls, key)) and isinstance(value, dict | DictConfig):
            found = _locate(cls, value, f"{key}.")
        else:
            try:
                OmegaConf.merge(OmegaConf.structured(cls), _nest(key, value))
                found = ""
            except OmegaConfBaseException:
                found = key
        if found:
            return found
    return ""


def _nest(key: str, value: Any) -> dict:
    for name in reversed(key.split(".")):
        value = {name: value}
    return value


def _describe(err: OmegaConfBaseException, cls: type, source: Source) -> str:
    """One line from an OmegaConf error: the field, the valid fields or the expected type."""
    full_key, owner = getattr(err, "full_key", None), getattr(err, "object_type", None)
    prefix = f"{source.where}: " if source.where and not source.key else ""
    if isinstance(err, ConfigKeyError) and full_key and dataclasses.is_dataclass(owner):
        names = ", ".join(f.name for f in dataclasses.fields(owner))
        return f"{prefix}unknown field {full_key!r}; valid fields: {names}"
    if isinstance(err, MissingMandatoryValue) and full_key:
        return f"{prefix}{full_key} is required"
    key = full_key or source.key or _locate(cls, source.values)
    hint = _hint_at(cls, key) if key else None
    if hint is not None:
        value = err.value if full_key else OmegaConf.select(OmegaConf.create(source.values), key)
        value = OmegaConf.to_object(value) if OmegaConf.is_config(value) else value
        return f"{prefix}{key}={value!r} must be {_type_name(hint)}"
    return f"{source.where or cls.__name__}: {str(err).splitlines()[0]}"


def _instantiate(node: Any, path: str) -> Any:
    """A merged node as Python objects, innermost dataclasses first, so a check that fails in a
    `__post_init__` is reported under its section's path (`policy.fusion: type='gated' ...`)."""
    if not isinstance(node, DictConfig):
        return OmegaConf.to_object(node) if isinstance(node, ListConfig) else node
    values = {str(k): _instantiate(node[k], f"{path}.{k}" if path else str(k)) for k in node}
    cls = OmegaConf.get_type(node)
    if not dataclasses.is_dataclass(cls):
        return values
    try:
        return cls(**values)
    except (ConfigError, TypeError, ValueError) as e:  # some checks raise plain exceptions
        section = path.rsplit(".", 1)[-1]
        named = not path or str(e).startswith(f"{section}:")  # the check names its section
        raise ConfigError(str(e) if named else f"{path}: {e}") from None


def build(cls: type, *sources: Source, path: str = "", label: str = "") -> Any:
    """`cls` (a dataclass) from its defaults with each source merged over the last, validated.

    OmegaConf checks the names and types of every source as it merges; the dataclasses'
    `__post_init__` checks run on the result. Errors are one-line `ConfigError`s; `path` is the
    dotted name of `cls` in its parent, `label` (a file) prefixes errors of the merged result.
    """
    merged = OmegaConf.structured(cls)
    for source in sources:
        try:
            merged = OmegaConf.merge(merged, source.values)
        except OmegaConfBaseException as e:
            raise ConfigError(_describe(e, cls, source)) from None
    try:
        return _instantiate(merged, path)
    except OmegaConfBaseException as e:
        raise ConfigError(_describe(e, cls, Source(label, merged))) from None
    except ConfigError as e:
        raise ConfigError(f"{label}: {e}" if label else str(e)) from None


def read_yaml(path: str | Path, what: str = "config", allow_empty: bool = True) -> DictConfig:
    """A YAML (or JSON) file whose top level is a mapping; anything else is one ConfigError."""
    path = Path(path)
    _check(path.is_file(), f"{path}: {what} file not found")
    try:
        data = OmegaConf.load(path)
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    except OmegaConfBaseException as e:
        raise ConfigError(f"{path}: {str(e).splitlines()[0]}") from None
    _check(isinstance(data, DictConfig), f"{path}: a {what} file must be a mapping of fields")
    _check(allow_empty or len(data) > 0, f"{path}: the {what} file is empty")
    return data


def parse_override(text: str) -> DictConfig:
    """'policy.unet.down_dims=[64,128]' -> {'policy': {'unet': {'down_dims': [64, 128]}}}."""
    key = text.split("=", 1)[0].strip()
    _check("=" in text, f"override {text!r} must look like section.field=value")
    _check(all(key.split(".")), f"override {text!r}: empty field name")
    try:
        return OmegaConf.from_dotlist([text.strip()])
    except (yaml.YAMLError, OmegaConfBaseException) as e:
        raise ConfigError(f"override {text!r}: {str(e).splitlines()[0]}") from None


def override_sources(overrides: list[str] | None) -> list[Source]:
    """Each `a.b=value` override as a layer for `build`."""
    return [
        Source(f"override {text!r}", parse_override(text), text.split("=", 1)[0].strip())
        for text in overrides or []
    ]
