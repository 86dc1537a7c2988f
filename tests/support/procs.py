"""Processes as Linux's /proc shows them: for the supervision tests (who is alive, whose child)."""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["alive", "children_of", "parent_of", "wait_gone"]


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state first, then ppid), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()


def alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    fields = _stat_fields(pid)
    return fields is not None and fields[0] != "Z"


def parent_of(pid: int) -> int | None:
    fields = _stat_fields(pid)
    return None if fields is None else int(fields[1])


def children_of(pid: int) -> set[int]:
    return {int(e.name) for e in Path("/proc").iterdir() if e.name.isdigit() and parent_of(int(e.name)) == pid}


def wait_gone(pids: list[int], within_s: float) -> list[int]:
    """Poll /proc until none of ``pids`` is alive or ``within_s`` (wall) passed; those still alive."""
    deadline = time.monotonic() + within_s
    while (left := [p for p in pids if alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left
