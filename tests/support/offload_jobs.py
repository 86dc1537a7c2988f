"""Jobs for the worker process in tests/flight_sw/test_offload.py (module level: the worker
imports them by name)."""

from __future__ import annotations

import os


def square(x: float) -> float:
    return x * x


def fail(why: str) -> None:
    raise ValueError(why)


def wait_for_fifo(path: str) -> str:
    """Blocks until someone opens ``path`` (a FIFO) for writing and writes a line: a job whose
    end the test decides."""
    with open(path) as f:
        return f.readline().strip()


def pid() -> int:
    return os.getpid()
