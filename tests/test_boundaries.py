"""Process boundaries of shared/DESIGN.md, checked on the source's imports.

Every ``.py`` under each package is parsed; an import is ``import x``, ``from x import``,
``importlib.import_module("x...")`` / ``import_module("x...")`` and ``__import__("x...")``
with a literal name (a computed name is reported as such: it cannot be checked). The
flight software talks MAVLink on its two ports only, so it may not import ``zenoh`` (the
ground network) either. A subprocess started with ``-m sitl`` is not an import.
"""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "flight_sw": {"sitl", "gcs", "zenoh"},
    "sitl": {"flight_sw", "gcs"},
    "gcs": {"flight_sw", "sitl"},
    "protocols": {"sitl", "flight_sw", "gcs"},
}
_DYNAMIC = {"import_module", "__import__"}
COMPUTED = "<computed>"  # a dynamic import whose module name is not a literal


def _call_name(func: ast.expr) -> str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return None


def imported_top_level(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports, statically or by a dynamic call."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and _call_name(node.func) in _DYNAMIC:
            arg = node.args[0] if node.args else next((k.value for k in node.keywords if k.arg == "name"), None)
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                if not arg.value.startswith("."):  # relative: stays inside the package
                    names.add(arg.value.split(".")[0])
            else:
                names.add(COMPUTED)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_the_design_allows(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package} has no source"
    forbidden = FORBIDDEN[package] | {COMPUTED}
    offenders = {str(f.relative_to(ROOT)): sorted(imported_top_level(f) & forbidden) for f in files}
    assert not {k: v for k, v in offenders.items() if v}


@pytest.mark.parametrize("source, found", [
    ("import os\nfrom sitl.plant import Plant\n", {"sitl"}),
    ("import sitl.plant as p\n", {"sitl"}),
    ("def f():\n    from gcs import station\n", {"gcs"}),
    ("import importlib\nm = importlib.import_module('sitl.plant')\n", {"sitl"}),
    ("from importlib import import_module\nm = import_module(name='gcs.up')\n", {"gcs"}),
    ("m = __import__('sitl')\n", {"sitl"}),
    ("import zenoh\n", {"zenoh"}),
    ("from zenoh import Config\n", {"zenoh"}),
    ("import importlib\nm = importlib.import_module('s' + 'itl')\n", {COMPUTED}),
    ("import importlib\nm = importlib.import_module('.mission', 'flight_sw')\n", set()),
    ("import subprocess\nsubprocess.run(['python', '-m', 'sitl', 'run'])\n", set()),
    ("from . import mission\nfrom .control import attitude\n", set()),
])
def test_the_checker_sees_every_form_of_import(tmp_path, source, found):
    bad = tmp_path / "x.py"
    bad.write_text(source)
    assert imported_top_level(bad) & (FORBIDDEN["flight_sw"] | {COMPUTED}) == found


def test_a_planted_violation_in_a_package_tree_is_reported(tmp_path, monkeypatch):
    """The whole test, not only the parser: a file deep in a copy of a package fails it."""
    pkg = tmp_path / "flight_sw" / "deep"
    pkg.mkdir(parents=True)
    (tmp_path / "flight_sw" / "ok.py").write_text("import math\n")
    (pkg / "sneaky.py").write_text("import importlib\nplant = importlib.import_module('sitl.plant')\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    with pytest.raises(AssertionError, match=r"flight_sw/deep/sneaky.py.*sitl"):
        test_package_imports_only_what_the_design_allows("flight_sw")
