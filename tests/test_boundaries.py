"""Process boundaries of shared/DESIGN.md, checked on the source's import statements."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "flight_sw": {"sitl", "gcs"},
    "sitl": {"flight_sw", "gcs"},
    "gcs": {"flight_sw", "sitl"},
    "protocols": {"sitl", "flight_sw", "gcs"},
}


def imported_top_level(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_the_design_allows(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package} has no source"
    offenders = {str(f.relative_to(ROOT)): sorted(imported_top_level(f) & FORBIDDEN[package]) for f in files}
    assert not {k: v for k, v in offenders.items() if v}


def test_the_checker_sees_a_forbidden_import(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text("import os\nfrom sitl.plant import Plant\n")
    assert imported_top_level(bad) & FORBIDDEN["flight_sw"] == {"sitl"}
