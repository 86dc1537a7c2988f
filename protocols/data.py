"""Where the shipped data files are: the MAVLink dialect and the example scenarios,
airframes, sequences and fault matrices.

Every process finds them here, through :mod:`importlib.resources`, so that a checkout,
an editable install and a wheel installed anywhere resolve the same names:

- the dialect XML is package data of :mod:`protocols.dialect`;
- the examples are the package ``sailplane_examples``, which is the repository's
  ``examples/`` folder (``[tool.setuptools.package-dir]`` in ``pyproject.toml``), so
  ``examples/scenarios/deploy.toml`` stays the path to edit and to quote in the docs.

A scenario (or airframe, or sequence) is named either by a path, used as given, or by a
bare name, the stem of a shipped example: ``deploy`` is ``<examples>/scenarios/deploy.toml``.
A name is bare when it has neither a slash nor a suffix (``./deploy`` is a path). :func:`resolve_scenario`
is the one lookup of a scenario; the plant, the launcher and the sequence runner call it.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

__all__ = [
    "EXAMPLES_PACKAGE",
    "EXAMPLE_KINDS",
    "UnknownExample",
    "UnreadableFile",
    "dialect_xml",
    "example_dir",
    "example_names",
    "examples_dir",
    "resolve_example",
    "read_text",
    "resolve_scenario",
]

EXAMPLES_PACKAGE = "sailplane_examples"
#: kind of example -> file suffix (the folder under ``examples/`` has the kind's name)
EXAMPLE_KINDS = {"scenarios": ".toml", "airframes": ".toml", "sequences": ".yaml", "faults": ".yaml"}
_KIND_SINGULAR = {"scenarios": "scenario", "airframes": "airframe", "sequences": "sequence",
                  "faults": "fault matrix"}


class UnknownExample(LookupError):
    """A bare name that is no shipped example: ``NAME: problem``, the problem listing the
    shipped ones."""

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


class UnreadableFile(ValueError):
    """A data file that cannot be read as text: ``FILE: problem`` on one line."""

    def __init__(self, source: str, problem: str) -> None:
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


def read_text(path: str | Path) -> str:
    """The text of a UTF-8 data file (scenario, airframe, sequence).

    Raises
    ------
    UnreadableFile
        Missing, a directory, not readable, not UTF-8: the reason in a few words, so that
        a loader can report ``FILE: problem`` instead of a traceback.
    """
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise UnreadableFile(source, "file not found") from None
    except IsADirectoryError:
        raise UnreadableFile(source, "is a directory, not a file") from None
    except PermissionError:
        raise UnreadableFile(source, "permission denied") from None
    except OSError as exc:
        raise UnreadableFile(source, f"cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:  # an embedded NUL byte in the path
        raise UnreadableFile(source, f"not a usable path: {exc}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UnreadableFile(source, f"not UTF-8 text: byte 0x{raw[exc.start]:02x} at "
                                     f"offset {exc.start}") from None


def _directory(package: str) -> Path:
    """The on-disk folder of a package (pip always unpacks wheels, so there is one)."""
    try:
        root = resources.files(package)
    except ModuleNotFoundError:  # an editable install made before pyproject mapped examples/
        raise RuntimeError(f"package {package} is not installed: reinstall sailplane "
                           "(make venv, or pip install -e .)") from None
    if not isinstance(root, Path):  # a zip import or a namespace package
        raise RuntimeError(f"package {package} is not a folder on disk ({root!r}); "
                           "install the sailplane wheel with pip")
    return root


def dialect_xml() -> Path:
    """Path of the sailplane MAVLink dialect XML (``protocols/dialect/sailplane.xml``)."""
    return _directory("protocols.dialect") / "sailplane.xml"


def examples_dir() -> Path:
    """The folder holding ``scenarios/``, ``airframes/``, ``sequences/`` and ``faults/``."""
    return _directory(EXAMPLES_PACKAGE)


def example_dir(kind: str) -> Path:
    """The folder of one kind of example (``"scenarios"``, ``"airframes"``, ``"sequences"``, ``"faults"``)."""
    if kind not in EXAMPLE_KINDS:
        raise ValueError(f"kind must be one of {', '.join(EXAMPLE_KINDS)}, got {kind!r}")
    return examples_dir() / kind


def example_names(kind: str) -> list[str]:
    """Sorted names (file stems) of the shipped examples of ``kind``, e.g. for ``--help``."""
    suffix = EXAMPLE_KINDS[kind] if kind in EXAMPLE_KINDS else ""
    return sorted(p.stem for p in example_dir(kind).glob(f"*{suffix}") if p.is_file())


def resolve_example(kind: str, name_or_path: str | Path) -> Path:
    """A path as given, or the shipped example of ``kind`` that a bare name names.

    Parameters
    ----------
    kind : {"scenarios", "airframes", "sequences", "faults"}
    name_or_path : str or Path
        A path (it has a slash or a suffix: ``./s``, ``runs/x/s.toml``, ``s.toml``) is
        returned unchanged and unchecked: the loader reports a missing or
        unreadable file. Otherwise it is the stem of a shipped example.

    Raises
    ------
    UnknownExample
        A bare name that is not a shipped example; the message lists those that are.
    """
    path, text = Path(name_or_path), str(name_or_path)
    if path.suffix or "/" in text or os.sep in text or not text:
        return path
    found = example_dir(kind) / f"{path.name}{EXAMPLE_KINDS[kind]}"
    if not found.is_file():
        raise UnknownExample(str(name_or_path), (
            f"no shipped {_KIND_SINGULAR[kind]} of that name (shipped: "
            f"{', '.join(example_names(kind))}; or give the path of a {EXAMPLE_KINDS[kind]} file)"))
    return found


def resolve_scenario(name_or_path: str | Path) -> Path:
    """:func:`resolve_example` for scenarios: ``deploy`` -> ``<examples>/scenarios/deploy.toml``."""
    return resolve_example("scenarios", name_or_path)
