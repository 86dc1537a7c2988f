"""Typed, validated reading of TOML data files (scenarios, airframes).

Every error names the file, the dotted field and what is wrong, so a user can fix a
scenario without reading code::

    examples/scenarios/deploy.toml: wind.beta_per_s: must be >= 0, got -0.1

Usage: wrap the parsed table in a :class:`Section`, read each field with a typed getter,
then call :meth:`Section.finish` so that unknown (misspelt) keys are refused too.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from protocols.data import UnreadableFile, read_text

__all__ = ["ConfigError", "Section", "load_toml"]

_REQUIRED = object()


class ConfigError(ValueError):
    """A data file is wrong: carries the file, the dotted field and the problem."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        problem = " ".join(problem.splitlines())  # one line, whatever a library said
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}: " if field else f"{source}: "
        super().__init__(where + problem)


def load_toml(path: str | Path) -> Section:
    """Parse a TOML file into a root :class:`Section`.

    Anything that keeps the file from being read as TOML (missing, a directory,
    unreadable, not UTF-8, not TOML) becomes a one-line ConfigError naming the file.
    """
    source = str(path)
    try:
        data = tomllib.loads(read_text(path))
    except UnreadableFile as exc:
        raise ConfigError(source, "", exc.problem) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    except ValueError as exc:  # an integer of more digits than int() converts (4300)
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays/tables
        raise ConfigError(source, "", "not valid TOML: nested too deeply") from None
    return Section(data, source=source)


def _show(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, so an error stays one short line."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _finite(value: int | float) -> float | None:
    """``float(value)``, or None when it is not finite (TOML integers may exceed a float)."""
    try:
        f = float(value)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


class Section:
    """One table of a data file, read field by field with validation."""

    def __init__(self, data: Mapping[str, Any], *, source: str, prefix: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(source, prefix, f"must be a table, got {type(data).__name__}")
        self._data = data
        self.source = source
        self.prefix = prefix
        self._seen: set[str] = set()

    def path(self, key: str) -> str:
        # a key with a dot, a space or a control character is quoted, as TOML would write it
        shown = key if key and all(c.isalnum() or c in "_-" for c in key) else json.dumps(key)
        return f"{self.prefix}.{shown}" if self.prefix else shown

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.source, self.path(key), problem)

    def keys(self) -> list[str]:
        """The keys present in this table (for tables whose keys are data)."""
        return list(self._data)

    def has(self, key: str) -> bool:
        return key in self._data

    def _get(self, key: str, default: Any) -> Any:
        self._seen.add(key)
        if key in self._data:
            return self._data[key]
        if default is _REQUIRED:
            raise self.error(key, "is required")
        return default

    def number(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        min: float | None = None,
        max: float | None = None,
        min_exclusive: bool = False,
    ) -> float:
        """A finite real number within [min, max] (or (min, max] with min_exclusive)."""
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {_show(value)}")
        value = _finite(value)
        if value is None:
            raise self.error(key, f"must be a finite number, got {_show(self._data[key])}")
        if min is not None:
            if min_exclusive and value <= min:
                raise self.error(key, f"must be > {min:g}, got {value:g}")
            if not min_exclusive and value < min:
                raise self.error(key, f"must be >= {min:g}, got {value:g}")
        if max is not None and value > max:
            raise self.error(key, f"must be <= {max:g}, got {value:g}")
        return value

    def integer(self, key: str, default: Any = _REQUIRED, *, min: int | None = None,
                max: int | None = None) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {_show(value)}")
        if min is not None and value < min:
            raise self.error(key, f"must be >= {min}, got {value}")
        if max is not None and value > max:
            raise self.error(key, f"must be <= {max}, got {value}")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {_show(value)}")
        return value

    def string(self, key: str, default: Any = _REQUIRED, *,
               choices: Sequence[str] | None = None) -> str:
        value = self._get(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {_show(value)}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got {_show(value)}")
        return value

    def vector(self, key: str, length: int, default: Any = _REQUIRED) -> tuple[float, ...]:
        value = self._get(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self.error(key, f"must be a list of {length} numbers, got {_show(value)}")
        floats = [f for f in map(_finite, value) if f is not None]
        if len(floats) != length:
            raise self.error(key, f"must be finite numbers, got {_show(value)}")
        return tuple(floats)

    def section(self, key: str, *, optional: bool = False) -> Section:
        """A sub-table; an absent optional one reads as empty (so defaults apply)."""
        value = self._get(key, {} if optional else _REQUIRED)
        return Section(value, source=self.source, prefix=self.path(key))

    def tables(self, key: str, *, optional: bool = True) -> list[Section]:
        """A TOML array of tables (``[[key]]``), one :class:`Section` per element.

        Elements are named ``prefix.key[i]`` in errors. An absent optional key reads as
        an empty list. Call :meth:`finish` on each element after reading it.
        """
        value = self._get(key, [] if optional else _REQUIRED)
        if not isinstance(value, (list, tuple)):
            raise self.error(key, f"must be a list of tables, got {type(value).__name__}")
        return [Section(item, source=self.source, prefix=f"{self.path(key)}[{i}]")
                for i, item in enumerate(value)]

    def finish(self) -> None:
        """Refuse keys that no getter read (typos must not pass silently)."""
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            raise self.error(unknown[0], "unknown field" + (
                f" (also: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""))
