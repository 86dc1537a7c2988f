"""The flight-software event catalogue as the ground reads it, and the SAILPLANE_EVENT args encoding.

``protocols/dialect/events.json`` lists every event the flight software declares (id, name,
severity, format, description). It is generated from the declarations by
``python -m flight_sw events --json > protocols/dialect/events.json``; a test fails when the two
differ. The ground decodes ``SAILPLANE_EVENT.event_id`` with :func:`catalogue` and never
imports the flight software.

``SAILPLANE_EVENT.args`` (char[40]) carries the occurrence's named arguments as compact JSON:
:func:`encode_args` shortens long strings and leaves out what still does not fit (``"~"``:
how many arguments were left out), so the field is always a valid JSON object of at most
:data:`ARGS_LEN` bytes; :func:`decode_args` reads it back.
"""

from __future__ import annotations

import json
import math
import string
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

__all__ = ["ARGS_LEN", "CATALOGUE_PATH", "SEVERITIES", "Catalogue", "EventInfo", "catalogue", "decode_args",
           "encode_args", "load_catalogue", "render"]

CATALOGUE_PATH = Path(__file__).resolve().parent / "dialect" / "events.json"
#: Bytes of SAILPLANE_EVENT.args.
ARGS_LEN = 40
#: MAV_SEVERITY names by value.
SEVERITIES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
_LEFT_OUT = "~"
_CUT = "~"  # ends a string that was cut
_MIN_CUT = 8  # characters a cut string keeps at least (with its ~)


@dataclass(frozen=True, slots=True)
class EventInfo:
    """One catalogue entry. ``severity`` is the MAV_SEVERITY value."""

    id: int
    name: str
    severity: int
    format: str
    description: str = ""

    @property
    def severity_name(self) -> str:
        return SEVERITIES[self.severity] if 0 <= self.severity < len(SEVERITIES) else str(self.severity)

    def render(self, args: Mapping[str, Any]) -> str:
        return render(self.format, args)


class Catalogue:
    """Events by id and by name."""

    def __init__(self, entries: list[EventInfo]) -> None:
        self.entries = tuple(entries)
        self.by_id = {e.id: e for e in self.entries}
        self.by_name = {e.name: e for e in self.entries}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    def get(self, event_id: int) -> EventInfo | None:
        return self.by_id.get(event_id)


def load_catalogue(path: str | Path = CATALOGUE_PATH) -> Catalogue:
    """Read a catalogue file; ValueError naming the entry that is malformed."""
    raw = json.loads(Path(path).read_text())
    if not isinstance(raw, list):
        raise ValueError(f"{path}: a list of events expected")
    out = []
    for i, e in enumerate(raw):
        try:
            sev = e["severity"]
            out.append(EventInfo(int(e["id"]), str(e["name"]), SEVERITIES.index(sev) if isinstance(sev, str) else int(sev),
                                 str(e["format"]), str(e.get("description", ""))))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: event {i}: {exc!r}") from None
    return Catalogue(out)


@lru_cache(maxsize=1)
def catalogue() -> Catalogue:
    """The shipped catalogue (read once)."""
    return load_catalogue()


def _compact(value: Any) -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, int):
        return value
    if isinstance(value, float):
        return float(f"{value:.6g}") if math.isfinite(value) else str(value)
    if isinstance(value, str):
        return value
    return str(getattr(value, "name", value))  # enums by name, anything else as text


def _dump(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode("ascii")


def _shrink(obj: dict[str, Any], limit: int) -> bytes | None:
    """``obj`` as JSON within ``limit`` bytes by cutting its strings (none below :data:`_MIN_CUT`), or None."""
    obj = dict(obj)
    raw = _dump(obj)
    while len(raw) > limit:  # cut the longest string, at most down to the next longest (share the room)
        strings = sorted((k for k, v in obj.items() if isinstance(v, str) and len(v) > _MIN_CUT),
                         key=lambda k: len(obj[k]), reverse=True)
        if not strings:
            return None
        v = obj[strings[0]]
        base = v[:-1] if v.endswith(_CUT) else v
        floor = max(_MIN_CUT - 1, len(obj[strings[1]]) - 1 if len(strings) > 1 else 0)
        keep = min(len(base) - 1, max(floor, len(base) - (len(raw) - limit) - (0 if v.endswith(_CUT) else 1)))
        obj[strings[0]] = base[:keep] + _CUT
        raw = _dump(obj)
    return raw


def encode_args(args: Mapping[str, Any], limit: int = ARGS_LEN) -> bytes:
    """Compact JSON of ``args`` in at most ``limit`` bytes, always a valid JSON object.

    Floats keep 6 significant digits; enums go by name. Too long: the longest strings are
    cut in turn (a trailing ``~`` marks each, none below 8 characters), sharing the room; if
    that is not enough the last arguments are left out (``"~": n`` says how many, when it
    fits). Declare the arguments that matter most first.
    """
    obj = {str(k): _compact(v) for k, v in args.items()}
    keys = list(obj)
    for n in range(len(keys), -1, -1):
        kept = {k: obj[k] for k in keys[:n]}
        left_out = len(keys) - n
        raw = _shrink({**kept, _LEFT_OUT: left_out} if left_out else kept, limit)
        if raw is None and left_out:
            raw = _shrink(kept, limit)
        if raw is not None:
            return raw
    return b"{}"


def decode_args(raw: bytes | str) -> dict[str, Any]:
    """The arguments of a SAILPLANE_EVENT; text that is not a JSON object comes back as ``{"_raw": text}``."""
    text = raw.decode("ascii", errors="replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
    text = text.rstrip("\x00")
    try:
        obj = json.loads(text) if text else {}
    except ValueError:
        return {"_raw": text}
    return obj if isinstance(obj, dict) else {"_raw": text}


class _Missing(dict):
    def __missing__(self, key: str) -> str:
        return "?"


def render(fmt: str, args: Mapping[str, Any]) -> str:
    """``fmt`` with ``args``: a missing argument reads ``?``; a value its spec cannot take, as text."""
    try:
        return string.Formatter().vformat(fmt, (), _Missing(args))
    except (ValueError, TypeError, IndexError, KeyError):
        fields = _Missing({k: str(v) for k, v in args.items()})
        plain = "".join(lit + ("{" + name + "}" if name is not None else "")
                        for lit, name, _, _ in string.Formatter().parse(fmt))
        try:
            return plain.format_map(fields)
        except (ValueError, IndexError, KeyError):
            return fmt
