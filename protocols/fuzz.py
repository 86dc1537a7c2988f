"""Fuzz input for the MAVLink ports: a test instrument, deterministic for a seed.

:class:`FrameFuzzer` makes the bytes that the property tests and ``sailplane bench fuzz``
(:mod:`gcs.bench_fuzz`) feed into the real receiving code of a port. Each call of
:meth:`FrameFuzzer.next` returns ``(kind, bytes)``, one datagram's worth, of one of
:data:`KINDS`:

``valid``
    a well-formed frame of one of the port's messages, every field in range;
``nonfinite``
    a well-formed frame (CRC valid) whose float fields are NaN, +inf or -inf;
``out_of_range``
    a well-formed frame whose integers sit at their type's extremes and floats at +-3e38;
``random``
    random bytes (1..300), with a start-of-frame byte now and then;
``truncated``
    a valid frame cut short (1 byte .. all but one);
``bitflip``
    a valid frame with 1..4 distinct bits flipped (the CRC-16 catches every 1..3-bit error
    in frames this short; a 4-bit error that keeps it valid would be a receiver's problem,
    as on a real link).

The first three are frames the parser must accept (their CRC is valid): what the receiver
does with their fields is its own check. The last three the parser should reject, except
by accident (random bytes that contain a valid frame: astronomically rare).

Pure: no I/O, its own :class:`random.Random`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from typing import Any

from protocols.framing import pack
from protocols.mavlink import dialect, new_mav

__all__ = ["ACCEPTED_KINDS", "KINDS", "REJECTED_KINDS", "FrameFuzzer", "float_fields", "message_frame"]

ACCEPTED_KINDS = ("valid", "nonfinite", "out_of_range")
REJECTED_KINDS = ("random", "truncated", "bitflip")
KINDS = ACCEPTED_KINDS + REJECTED_KINDS

_INT_RANGES = {
    "int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, (1 << 8) - 1),
    "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
    "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
    "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1),
    "uint8_t_mavlink_version": (0, 255),
}
_NONFINITE = (math.nan, math.inf, -math.inf)
_FLOAT_MAX = 3.0e38  # about float32's largest


def _value(ftype: str, rng: random.Random, flavour: str) -> Any:
    if ftype in ("float", "double"):
        if flavour == "nonfinite":
            return rng.choice(_NONFINITE)
        if flavour == "out_of_range":
            return rng.choice((_FLOAT_MAX, -_FLOAT_MAX))
        return rng.uniform(-10.0, 10.0)
    if ftype == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 8)))
    lo, hi = _INT_RANGES[ftype]
    if flavour == "out_of_range":
        return rng.choice((lo, hi))
    return rng.randint(max(lo, 0), min(hi, 100))


def message_frame(mav: Any, msg_class: Any, rng: random.Random, flavour: str = "valid",
                  fields: dict[str, Any] | None = None) -> bytes:
    """One packed frame of ``msg_class`` from ``mav`` with random fields of ``flavour``.

    ``flavour`` is ``valid``, ``nonfinite`` (floats NaN/inf; integers valid) or
    ``out_of_range`` (integers at their extremes, floats at +-3e38). ``fields`` sets
    the named fields the message has (a lockstep stamp: ``{"time_usec": t}``).
    """
    lengths = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths))
    fields = fields or {}
    args = []
    for name, ftype in zip(msg_class.fieldnames, msg_class.fieldtypes):
        n = lengths.get(name, 0)
        if name in fields:
            args.append(fields[name])
        elif ftype == "char":
            args.append(_value(ftype, rng, flavour)[: n or None])
        elif n:
            args.append([_value(ftype, rng, flavour) for _ in range(n)])
        else:
            args.append(_value(ftype, rng, flavour))
    return pack(mav, msg_class(*args))


class FrameFuzzer:
    """Seeded stream of fuzz datagrams for a port whose messages are ``message_names``.

    Parameters
    ----------
    message_names : sequence of str
        Dialect message names the port receives (``"HIL_ACTUATOR_CONTROLS"``); the
        valid frames and the bases of truncations and bit flips are drawn from them.
    seed : int
        The generator's seed: the same seed gives the same stream.
    weights : dict, optional
        Relative weight of each kind (default: equal).
    source : (int, int)
        System and component ids of the frames.
    """

    def __init__(self, message_names: Sequence[str], seed: int = 0, weights: dict[str, float] | None = None,
                 source: tuple[int, int] = (1, 1)) -> None:
        d = dialect()
        by_name = {cls.msgname if hasattr(cls, "msgname") else cls.name: cls for cls in d.mavlink_map.values()}
        unknown = [n for n in message_names if n not in by_name]
        if unknown or not message_names:
            raise ValueError(f"not messages of the dialect: {unknown or 'none given'}")
        self.classes = [by_name[n] for n in message_names]
        self.rng = random.Random(seed)
        self.mav = new_mav(*source)
        w = weights or {}
        bad = set(w) - set(KINDS)
        if bad:
            raise ValueError(f"unknown fuzz kinds {sorted(bad)} (one of {KINDS})")
        self.kinds = list(KINDS)
        #: fields set in every frame that has them (message_frame's ``fields``)
        self.fields: dict[str, Any] = {}
        self.weights = [float(w.get(k, 1.0)) for k in KINDS]

    def frame(self, flavour: str = "valid") -> bytes:
        """A CRC-valid frame of one of the port's messages."""
        return message_frame(self.mav, self.rng.choice(self.classes), self.rng, flavour, self.fields)

    def next(self) -> tuple[str, bytes]:
        """One ``(kind, datagram)``."""
        rng = self.rng
        kind = rng.choices(self.kinds, self.weights)[0]
        if kind in ACCEPTED_KINDS:
            return kind, self.frame(kind)
        if kind == "random":
            data = bytearray(rng.randbytes(rng.randrange(1, 300)))
            if rng.random() < 0.5:
                data[rng.randrange(len(data))] = rng.choice((0xFD, 0xFE))
            return kind, bytes(data)
        frame = bytearray(self.frame())
        if kind == "truncated":
            return kind, bytes(frame[: rng.randrange(1, len(frame))])
        for bit in rng.sample(range(len(frame) * 8), rng.randrange(1, 5)):  # distinct: no flip undoes another
            frame[bit >> 3] ^= 1 << (bit & 7)
        return kind, bytes(frame)


def float_fields(msg: Any) -> list[float]:
    """Every float value of a decoded message (arrays flattened): for finiteness checks."""
    out: list[float] = []
    for name, ftype in zip(msg.fieldnames, msg.fieldtypes):
        if ftype in ("float", "double"):
            v = getattr(msg, name)
            out.extend(v if isinstance(v, (list, tuple)) else [v])
    return out

