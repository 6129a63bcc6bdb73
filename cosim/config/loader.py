"""Load a TOML file and ``--set`` overrides into a validated :class:`SimConfig`.

Every problem is collected and reported at once, one line each, as
``FILE: dotted.key: message (got VALUE)``.
"""

from __future__ import annotations

import difflib
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from cosim.config.events import WRITTEN_DURATION
from cosim.config.models import SimConfig


class ConfigError(Exception):
    """A configuration that cannot be used; ``lines`` holds one message per problem."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


@dataclass(frozen=True)
class LoadedConfig:
    """A validated config plus the exact text it came from."""

    config: SimConfig
    path: Path
    text: str
    overrides: tuple[str, ...]


def load_config(path: str | Path, overrides: typing.Sequence[str] = ()) -> LoadedConfig:
    """Read, override and validate a config file.

    Parameters
    ----------
    path : path of a TOML file.
    overrides : ``"dotted.key=value"`` strings; values are parsed as TOML
        values, and a bare word that is not valid TOML is taken as a string.

    Raises
    ------
    ConfigError
        With every problem found, each line naming the file and the key.
    """
    path = Path(path)
    text, data = read_toml(path)
    if not data:
        raise ConfigError([f"{path}: the file sets nothing (an empty config would run 60 s of defaults; "
                           "write at least name = \"...\")"])
    return LoadedConfig(overridden(data, overrides, str(path)), path, text, tuple(overrides))


def overridden(data: dict[str, Any], overrides: typing.Sequence[str], source: str) -> SimConfig:
    """Apply ``overrides`` to the parsed document ``data`` (in place) and validate it.

    A run the overrides shorten keeps the events between its new end and the ``duration_s``
    the document writes (the end-of-run rule, :mod:`cosim.config.events`).

    Raises
    ------
    ConfigError
        With every problem, each line starting with ``source``.
    """
    written = data.get("duration_s", SimConfig.model_fields["duration_s"].default)
    problems = apply_overrides(data, overrides)
    if problems:
        raise ConfigError([f"{source}: {line}" for line in problems])
    is_number = isinstance(written, int | float) and not isinstance(written, bool) and math.isfinite(written)
    return validate_data(data, source, float(written) if is_number else None)


def read_toml(path: Path) -> tuple[str, dict[str, Any]]:
    """The text of a TOML file and its parsed document; ConfigError naming the file otherwise."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"{path}: cannot read the file ({exc})"]) from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"{path}: invalid TOML: {exc}"]) from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise ConfigError([f"{path}: invalid TOML: arrays or tables nested too deeply"]) from None


def validate_data(data: dict[str, Any], source: str, written_duration_s: float | None = None) -> SimConfig:
    """Validate a parsed TOML document, raising :class:`ConfigError` with all problems.

    ``written_duration_s``: the ``duration_s`` of the document before overrides shortened it
    (:func:`overridden`); events up to it are allowed.
    """
    context = None if written_duration_s is None else {WRITTEN_DURATION: written_duration_s}
    try:
        return SimConfig.model_validate(data, context=context)
    except ValidationError as exc:
        raise ConfigError([f"{source}: {line}" for line in format_errors(exc)]) from None


def apply_overrides(data: dict[str, Any], overrides: typing.Sequence[str]) -> list[str]:
    """Set each ``key.path=value`` in ``data`` in place; return problems as messages."""
    problems = []
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            problems.append(f"--set {item!r}: expected key.path=value")
            continue
        parts = key.split(".")
        node: Any = data
        for depth, part in enumerate(parts[:-1]):
            node = _descend(node, part)
            if node is None:
                problems.append(f"{'.'.join(parts[: depth + 1])}: --set cannot descend into this key (got {item!r})")
                break
        else:
            _assign(node, parts[-1], _parse_value(raw.strip()), problems, key)
    return problems


def _index(part: str) -> int | None:
    """A list index spelled in ASCII digits (``str.isdigit`` also takes "²"), else None."""
    return int(part) if part.isascii() and part.isdigit() else None


def _descend(node: Any, part: str) -> Any:
    if isinstance(node, list):
        i = _index(part)
        return node[i] if i is not None and i < len(node) else None
    if isinstance(node, dict):
        return node.setdefault(part, {})
    return None


def _assign(node: Any, part: str, value: Any, problems: list[str], key: str) -> None:
    if isinstance(node, dict):
        node[part] = value
    elif isinstance(node, list) and (i := _index(part)) is not None and i < len(node):
        node[i] = value
    else:
        problems.append(f"{key}: --set cannot assign here (got {value!r})")


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return raw


def format_errors(exc: ValidationError) -> list[str]:
    """Turn pydantic errors into ``dotted.key: message (got VALUE)`` lines."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = [str(p) for p in err["loc"]]
        dotted = ".".join(loc) or "(top level)"
        message = err["msg"]
        if message.startswith("Value error, "):
            message = message[len("Value error, ") :]
        if err["type"] == "extra_forbidden":
            message = "unknown key" + _hint(loc)
        value = err.get("input")
        # a cross-field check on a whole table already names the offending values
        shown = "" if isinstance(value, dict) else f" (got {_short(value)})"
        lines.append(f"{dotted}: {message}{shown}")
    return lines


def _hint(loc: list[str]) -> str:
    fields = _fields_at(SimConfig, loc[:-1])
    close = difflib.get_close_matches(loc[-1], fields, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f"; expected one of: {', '.join(sorted(fields))}"


def _fields_at(model: type[BaseModel], loc: list[str]) -> list[str]:
    for part in loc:
        if part.isdigit():
            continue
        field = model.model_fields.get(part)
        sub = _model_in(field.annotation) if field is not None else None
        if sub is None:
            return []
        model = sub
    return list(model.model_fields)


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
