"""SWEEP.toml: a base config, a grid of overrides, zipped axes and replicates.

A sweep file names a base config and the keys to vary::

    base = "../smoke.toml"          # relative to the sweep file
    seed = 1                        # root of every run's seed
    replicates = 2                  # runs per grid point, each with its own seed
    tail_s = 0.5                    # optional: channel metrics of each run's last 0.5 s

    [set]                           # fixed overrides for every run
    duration_s = 1.0

    [grid]                          # cartesian product of these axes
    "firmware.tx_schedule" = ["dual_phase", "periodic_random"]

    [[zip]]                         # axes that vary together (equal lengths)
    "formation.count" = [5, 10]
    "formation.spacing_m" = [1.0, 0.5]

Grid axes, then zip groups, form the axes of one cartesian product, in file
order (the last varies fastest); point ``p`` of that product and replicate
``r`` make run ``p * replicates + r``, named ``<name>-p<p>-r<r>``. Its seed is
drawn from ``SeedSequence(seed, spawn_key=(p, r))``, so adding replicates
never changes the seeds of the existing runs. Every run is validated with the
config loader before anything runs, and all problems are reported at once.
"""

from __future__ import annotations

import difflib
import itertools
import json
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cosim.config.loader import ConfigError, LoadedConfig, load_config, overridden, read_toml

RESERVED_KEYS = ("name", "seed")  # the sweep sets these for every run
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,150}$"
Axis = Annotated[list[Any], Field(min_length=1)]


class SweepSpec(BaseModel):
    """The validated contents of a sweep file (strict, frozen, no unknown keys)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    base: Annotated[str, Field(min_length=1)]
    name: Annotated[str, Field(pattern=NAME_PATTERN)] | None = None
    seed: Annotated[int, Field(ge=0, lt=2**128)]
    replicates: Annotated[int, Field(ge=1, le=100_000)] = 1
    # steady-state channel metrics over each run's last tail_s (cosim.analysis.windows.tail_metrics)
    tail_s: Annotated[float, Field(gt=0)] | None = None
    fixed: dict[str, Any] = Field(default={}, alias="set")
    grid: dict[str, Axis] = {}
    zipped: list[dict[str, Axis]] = Field(default=[], alias="zip")

    @field_validator("fixed", "grid", mode="before")
    @classmethod
    def _flatten_table(cls, value: Any) -> Any:
        return flatten(value) if isinstance(value, dict) else value

    @field_validator("zipped", mode="before")
    @classmethod
    def _flatten_groups(cls, value: Any) -> Any:
        if not isinstance(value, list):
            return value
        return [flatten(group) if isinstance(group, dict) else group for group in value]

    @model_validator(mode="after")
    def _check(self) -> SweepSpec:
        problems = _key_problems(self) + _zip_problems(self)
        if problems:
            raise ValueError("\n".join(problems))
        return self

    def axes(self) -> list[list[dict[str, Any]]]:
        """The product's axes: one per grid key, then one per zip group; items are key -> value."""
        axes = [[{key: value} for value in values] for key, values in self.grid.items()]
        for group in self.zipped:
            n = len(next(iter(group.values())))
            axes.append([{key: values[i] for key, values in group.items()} for i in range(n)])
        return axes

    def axis_keys(self) -> list[str]:
        """Every varied key, grid keys first, in file order."""
        return [*self.grid, *(key for group in self.zipped for key in group)]

    def points(self) -> list[dict[str, Any]]:
        """The grid points in run order: key -> value of every varied key."""
        return [_merge(items) for items in itertools.product(*self.axes())]


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: where it sits in the grid, its seed and its config overrides."""

    index: int
    point: int
    replicate: int
    seed: int
    name: str
    values: Mapping[str, Any]
    overrides: tuple[str, ...]
    resolved_json: str = ""

    @property
    def file_name(self) -> str:
        """Its result's file name, as :func:`cosim.core.runner.result_path` names it."""
        return f"{self.name}.h5"


@dataclass(frozen=True)
class Sweep:
    """A sweep file with its base config and every run validated."""

    spec: SweepSpec
    path: Path
    text: str
    name: str
    base: LoadedConfig
    runs: tuple[SweepRun, ...]


def flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"radio": {"loss_probability": x}}`` -> ``{"radio.loss_probability": x}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, f"{dotted}."))
        else:
            out[dotted] = value
    return out


def derive_seed(sweep_seed: int, point: int, replicate: int) -> int:
    """The run's root seed: 63 bits from ``SeedSequence(sweep_seed, spawn_key=(point, replicate))``."""
    if min(sweep_seed, point, replicate) < 0:
        raise ValueError(f"seed, point and replicate must be non-negative, got {(sweep_seed, point, replicate)}")
    state = np.random.SeedSequence(sweep_seed, spawn_key=(point, replicate)).generate_state(1, np.uint64)
    return int(state[0]) >> 1


def toml_value(value: Any) -> str:
    """``value`` as a TOML inline value, for a ``key=value`` override string."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # 'inf', '-inf' and 'nan' are TOML too
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"cannot write {type(value).__name__} as a TOML override value (got {value!r})")


def expand(spec: SweepSpec, name: str) -> list[SweepRun]:
    """Every run of ``spec``: points in product order, replicates innermost."""
    fixed = [f"{key}={toml_value(value)}" for key, value in spec.fixed.items()]
    runs: list[SweepRun] = []
    for point, values in enumerate(spec.points()):
        varied = [f"{key}={toml_value(value)}" for key, value in values.items()]
        for replicate in range(spec.replicates):
            seed = derive_seed(spec.seed, point, replicate)
            run_name = f"{name}-p{point:05d}-r{replicate:03d}"
            overrides = (*fixed, *varied, f"name={toml_value(run_name)}", f"seed={seed}")
            runs.append(SweepRun(len(runs), point, replicate, seed, run_name, values, overrides))
    return runs


def build_config(text: str, source: str, overrides: Sequence[str]) -> LoadedConfig:
    """Validate the config ``text`` with ``overrides`` applied, exactly as ``cosim run --set`` does.

    Raises
    ------
    ConfigError
        With every problem, each line starting with ``source``.
    """
    return LoadedConfig(overridden(tomllib.loads(text), overrides, source), Path(source), text, tuple(overrides))


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file, its base config, and validate every run.

    Raises
    ------
    ConfigError
        With every problem of the sweep file, or of the base config, or of
        each grid point (one line each, nothing has run).
    """
    path = Path(path)
    spec, text = _load_spec(path)
    name = spec.name or path.stem
    if spec.name is None and not _valid_name(name):
        raise ConfigError([f"{path}: name: the file stem is not a valid sweep name; set name (got {name!r})"])
    base = load_config(path.parent / spec.base)
    runs = _validated(expand(spec, name), base, path)
    return Sweep(spec, path, text, name, base, tuple(runs))


def _load_spec(path: Path) -> tuple[SweepSpec, str]:
    text, data = read_toml(path)
    try:
        return SweepSpec.model_validate(data), text
    except ValidationError as exc:
        raise ConfigError([f"{path}: {line}" for line in _format_errors(exc)]) from None


def _validated(runs: list[SweepRun], base: LoadedConfig, path: Path) -> list[SweepRun]:
    """Each run with its resolved config; a point's problems are reported once, for its first run."""
    out, errors, failed = [], [], set()
    for run in runs:
        if run.point in failed:
            continue
        values = ", ".join(f"{k}={toml_value(v)}" for k, v in run.values.items())
        try:
            cfg = build_config(base.text, str(base.path), run.overrides).config
        except ConfigError as exc:
            failed.add(run.point)
            prefix = f"{base.path}: "
            errors += [f"{path}: point {run.point} ({values}): {line.removeprefix(prefix)}" for line in exc.lines]
            continue
        out.append(replace(run, resolved_json=cfg.model_dump_json()))
    if errors:
        raise ConfigError(errors)
    return out


def _key_problems(spec: SweepSpec) -> list[str]:
    tables = [("set", spec.fixed), ("grid", spec.grid)]
    tables += [(f"zip.{i}", group) for i, group in enumerate(spec.zipped)]
    seen: dict[str, str] = {}
    problems = []
    for where, table in tables:
        for key in table:
            if not all(part.strip() == part and part and "=" not in part for part in key.split(".")):
                problems.append(f"{where}.{key}: not a dotted config key (got {key!r})")
            elif key.split(".")[0] in RESERVED_KEYS:
                problems.append(f"{where}.{key}: the sweep sets name and seed of every run (got {key!r})")
            elif key in seen:
                problems.append(f"{where}.{key}: key already varied or set in {seen[key]} (got {key!r})")
            seen.setdefault(key, where)
    return problems


def _zip_problems(spec: SweepSpec) -> list[str]:
    problems = []
    for i, group in enumerate(spec.zipped):
        lengths = {key: len(values) for key, values in group.items()}
        if not lengths:
            problems.append(f"zip.{i}: a zip group needs at least one axis (got {{}})")
        elif len(set(lengths.values())) > 1:
            problems.append(f"zip.{i}: zipped axes must have equal lengths (got {lengths})")
    return problems


def _format_errors(exc: ValidationError) -> list[str]:
    """``dotted.key: message (got VALUE)`` lines; cross-field problems are already such lines."""
    lines = []
    for err in exc.errors(include_url=False):
        message = err["msg"].removeprefix("Value error, ")
        if not err["loc"]:
            lines += message.splitlines()
            continue
        dotted = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            message = "unknown key" + _hint(str(err["loc"][-1]))
        value = err.get("input")
        lines.append(f"{dotted}: {message}" + ("" if isinstance(value, dict) else f" (got {_short(value)})"))
    return lines


def _hint(key: str) -> str:
    fields = sorted(f.alias or name for name, f in SweepSpec.model_fields.items())
    close = difflib.get_close_matches(key, fields, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f"; expected one of: {', '.join(fields)}"


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _merge(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for item in items:
        merged.update(item)
    return merged


def _valid_name(name: str) -> bool:
    return re.fullmatch(NAME_PATTERN, name) is not None
