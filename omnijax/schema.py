"""The config schema's building blocks: field parsers, one table parser, and `ConfigError`.

A config is a table of tables (what `tomllib` returns). Each table is parsed by `parse_table` against
a *spec*, a mapping key -> parser; a parser is a callable (path, value) -> parsed value that raises
`ConfigError` naming the path, the value and the bound:

    >>> parse_table("gains", {"eps": 0}, {"eps": Real(lo=0.0)})
    ConfigError: gains.eps = 0 must be > 0

The parsers are small frozen dataclasses (`Real`, `Integer`, `Vector`, `Choice`, `Boolean`,
`UnitInterval`, `ListOf`, `RealOrVector`), so a spec is plain data that can be read, compared and
documented. `parse_into` builds a frozen dataclass from a table: the parsers come from each field's
`field(..., parse=...)` metadata and the defaults from the dataclass itself, so every default is
written once, where the type is declared. `read_toml` reads a config file's tables, refusing what
is no config with a `ConfigError` naming the file. `omnijax.config` states the simulation's schema with these
pieces and `tuning` states its own tables (`[sampling]`, `[tune]`, `[cost]`, ...) the same way.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NoReturn, TypeVar

Parser = Callable[[str, Any], Any]
T = TypeVar("T")

# A value echoed in a message is cut to this many characters (a 10^6-entry list is not printed whole).
_ECHO_CHARS = 120

MAX_SEED = 2**32 - 1
"""The largest seed: `jax.random.PRNGKey` takes a seed of 32 bits whether or not 64-bit mode is on."""

MAX_SAMPLES = 2**31 - 1
"""The largest sample count or sample index: indices are int32 (`jax.random.fold_in` folds in 32 bits)."""


class ConfigError(ValueError):
    """A user input that is out of range, of the wrong type or unknown; the message says which."""


def abridged(value: Any) -> str:
    """repr(value), cut to a readable length."""
    text = repr(value)
    return text if len(text) <= _ECHO_CHARS else text[: _ECHO_CHARS - 5] + " ...]"


def fail(path: str, value: Any, bound: str) -> NoReturn:
    """Raise ConfigError("<path> = <value> <bound>")."""
    raise ConfigError(f"{path} = {abridged(value)} {bound}")


def number(
    path: str, value: Any, *, lo=None, hi=None, strict: bool = True, integer: bool = False, hi_strict: bool = True
):
    """`value` as a float (an int if `integer`), or ConfigError: a number (bool is not one), finite, and
    > lo (>= lo if not strict), < hi (<= hi if not hi_strict) where given."""
    what = "must be an integer" if integer else "must be a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(path, value, what)
    if integer and not isinstance(value, int):
        fail(path, value, what)
    if not math.isfinite(value):
        fail(path, value, "must be finite (no NaN or inf)")
    if lo is not None and (value <= lo if strict else value < lo):
        fail(path, value, f"must be {'>' if strict else '>='} {lo}")
    if hi is not None and (value >= hi if hi_strict else value > hi):
        fail(path, value, f"must be {'<' if hi_strict else '<='} {hi}")
    return value if integer else float(value)


def check_keys(section: str, table: Any, known: Sequence[str]) -> None:
    """ConfigError unless `table` is a table whose keys are all in `known`."""
    if not isinstance(table, Mapping):
        fail(section, table, "must be a table")
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(f"{section}: unknown key {unknown[0]!r}; known keys are {', '.join(sorted(known))}")


# ----------------------------------------------------------------------------------------------------
# Parsers: (path, value) -> parsed value.


@dataclasses.dataclass(frozen=True)
class Real:
    """A finite number > lo (>= lo if not strict) and < hi (<= hi if not hi_strict); a float."""

    lo: float | None = None
    hi: float | None = None
    strict: bool = True
    hi_strict: bool = True

    def __call__(self, path: str, value: Any) -> float:
        return number(path, value, lo=self.lo, hi=self.hi, strict=self.strict, hi_strict=self.hi_strict)


POSITIVE = Real(lo=0.0)
NONNEGATIVE = Real(lo=0.0, strict=False)


@dataclasses.dataclass(frozen=True)
class Integer:
    """An integer >= lo (and <= hi where given)."""

    lo: int | None = None
    hi: int | None = None

    def __call__(self, path: str, value: Any) -> int:
        return number(path, value, lo=self.lo, hi=self.hi, strict=False, hi_strict=False, integer=True)


SEED = Integer(lo=0, hi=MAX_SEED)
"""A random seed: an integer in [0, 2^32 - 1]."""


@dataclasses.dataclass(frozen=True)
class UnitInterval:
    """A number in the open interval (0, 1)."""

    def __call__(self, path: str, value: Any) -> float:
        v = number(path, value)
        if not 0.0 < v < 1.0:
            fail(path, v, "must lie in (0, 1)")
        return v


@dataclasses.dataclass(frozen=True)
class Boolean:
    """true or false."""

    def __call__(self, path: str, value: Any) -> bool:
        if not isinstance(value, bool):
            fail(path, value, "must be true or false")
        return value


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of the strings `choices`."""

    choices: tuple

    def __call__(self, path: str, value: Any) -> str:
        if not isinstance(value, str) or value not in self.choices:
            fail(path, value, f"must be one of {', '.join(map(repr, self.choices))}")
        return value


@dataclasses.dataclass(frozen=True)
class Vector:
    """A list of exactly n entries, each parsed by `item` (path[i]); a list."""

    item: Parser = Real()
    n: int = 3

    def __call__(self, path: str, value: Any) -> list:
        if not isinstance(value, (list, tuple)):
            fail(path, value, f"must be a list of {self.n} numbers")
        if len(value) != self.n:
            fail(path, value, f"must have exactly {self.n} entries, not {len(value)}")
        return [self.item(f"{path}[{i}]", v) for i, v in enumerate(value)]


@dataclasses.dataclass(frozen=True)
class ListOf:
    """A non-empty list (at least `min_len` entries) of entries parsed by `item`; a tuple."""

    item: Parser = Real()
    min_len: int = 1
    what: str = "numbers"

    def __call__(self, path: str, value: Any) -> tuple:
        if not isinstance(value, list) or len(value) < self.min_len:
            fail(path, value, f"must be a non-empty list of {self.what}")
        return tuple(self.item(f"{path}[{i}]", v) for i, v in enumerate(value))


@dataclasses.dataclass(frozen=True)
class RealOrVector:
    """One number for all three axes, or a list of three (as `sim.torque_max`); a list of three."""

    item: Real = Real()

    def __call__(self, path: str, value: Any) -> list:
        if isinstance(value, list):
            return Vector(self.item)(path, value)
        return [self.item(path, value)] * 3


@dataclasses.dataclass(frozen=True)
class OrInfinity:
    """inf (no limit), or what `item` accepts."""

    item: Parser = Real()

    def __call__(self, path: str, value: Any):
        if isinstance(value, float) and value == math.inf:
            return value
        return self.item(path, value)


# ----------------------------------------------------------------------------------------------------
# Tables.


def parse_table(section: str, table: Any, spec: Mapping[str, Parser]) -> dict:
    """Check the keys of `table` against `spec` and parse each value given; {key: parsed}."""
    check_keys(section, table, list(spec))
    return {key: spec[key](f"{section}.{key}", value) for key, value in table.items()}


def field(default: Any, parse: Parser) -> Any:
    """A dataclass field with its default and the parser of its config key."""
    return dataclasses.field(default=default, metadata={"parse": parse})


def spec_of(cls: type) -> dict[str, Parser]:
    """The spec {key: parser} of a dataclass whose fields were declared with `field`."""
    return {f.name: f.metadata["parse"] for f in dataclasses.fields(cls) if "parse" in f.metadata}


def parse_into(cls: type[T], section: str, table: Any, overrides: Mapping[str, Any] | None = None) -> T:
    """The dataclass `cls` from a config table: the keys given parsed by `spec_of(cls)`, the others at
    their defaults. `overrides` (e.g. command-line options; None values are ignored) replace keys of
    the table and are parsed the same way; a message names both, e.g. `sampling.n (--n)`."""
    spec = spec_of(cls)
    values = parse_table(section, table, spec)
    for key, value in (overrides or {}).items():
        if value is not None:
            values[key] = spec[key](f"{section}.{key} (--{key.replace('_', '-')})", value)
    return cls(**values)


def defaults_of(cls: type) -> dict:
    """The defaults of a NamedTuple or dataclass as config values: tuples become lists."""
    if dataclasses.is_dataclass(cls):
        items = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    else:
        items = dict(cls._field_defaults)  # type: ignore[attr-defined]
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in items.items()}


MAX_CONFIG_BYTES = 16 * 2**20
"""The largest config file read (a config of the project is a few kB; /dev/zero is endless)."""


def read_toml(path) -> dict:
    """The tables of a TOML file (tomllib), or a ConfigError naming the file and what is wrong: not
    readable, larger than MAX_CONFIG_BYTES, not UTF-8, not TOML, or nested too deep to parse. A UTF-8
    byte-order mark at the start is skipped."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_CONFIG_BYTES // 2**20} MiB, the most a config file may hold")
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")  # a byte-order mark (Windows editors) is no TOML
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {data[e.start]:#04x} at offset {e.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{path}: arrays or tables nested too deep to parse") from None
