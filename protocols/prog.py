"""How a program names itself in its usage line when the ``sailplane`` command runs it.

``sailplane sitl ...`` runs ``python -m sitl run ...``, ``sailplane fsw design`` runs
``python -m flight_sw design``: the program's usage and error lines should name what the
user typed, not the module. The ``sailplane`` command puts that command line in the
environment variable :data:`PROG_ENV`, for the parser that parses the user's arguments;
the program reads it once with :func:`typed_prog` (which also removes it, so the program's
own children do not inherit it).
"""

from __future__ import annotations

import os

__all__ = ["PROG_ENV", "typed_prog"]

PROG_ENV = "SAILPLANE_PROG"


def typed_prog() -> str | None:
    """The command line the user typed (``"sailplane fsw design"``), or None when the
    program was started directly (``python -m ...``)."""
    return os.environ.pop(PROG_ENV, None) or None
