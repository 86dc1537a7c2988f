"""The wheel holds every package and data file, and the data are found wherever it is installed.

The install itself (wheel built, installed in a fresh virtualenv, plant and flight software
run from outside the checkout) is CI's ``.ci/wheel_smoke``; these are the fast checks of
what it relies on.
"""

import fnmatch
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from protocols import data

ROOT = Path(__file__).resolve().parent.parent
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PACKAGES = set(CONFIG["packages"])
CODE = ("protocols", "sitl", "flight_sw", "gcs")


def test_every_folder_of_code_is_a_listed_package_with_an_init():
    folders = {p.parent for top in CODE for p in (ROOT / top).rglob("*.py") if "__pycache__" not in p.parts}
    names = {".".join(f.relative_to(ROOT).parts) for f in folders}
    assert names <= PACKAGES, f"missing from pyproject.toml [tool.setuptools] packages: {sorted(names - PACKAGES)}"
    assert all((f / "__init__.py").is_file() for f in folders), sorted(
        str(f.relative_to(ROOT)) for f in folders if not (f / "__init__.py").is_file())


def test_every_example_file_is_package_data():
    mapped = Path(CONFIG["package-dir"][data.EXAMPLES_PACKAGE])
    assert (ROOT / mapped).resolve() == data.examples_dir().resolve()
    patterns = CONFIG["package-data"]
    for kind, suffix in data.EXAMPLE_KINDS.items():
        files = sorted((ROOT / mapped / kind).iterdir())
        assert files, kind
        package = f"{data.EXAMPLES_PACKAGE}.{kind}"
        assert package in PACKAGES
        shipped = [f.name for f in files if any(fnmatch.fnmatch(f.name, p) for p in patterns[package])]
        assert shipped == [f.name for f in files], f"{kind}: not shipped: {set(f.name for f in files) - set(shipped)}"
        assert all(f.suffix == suffix for f in files)
    assert fnmatch.filter(["sailplane.xml"], patterns["protocols.dialect"][0])


def test_a_bare_name_is_a_shipped_example_and_a_path_is_used_as_given(tmp_path):
    assert data.resolve_scenario("deploy") == data.example_dir("scenarios") / "deploy.toml"
    assert data.resolve_example("sequences", "deploy_checkout").is_file()
    for given in ("deploy.toml", "./deploy", str(tmp_path / "x.toml")):
        assert data.resolve_scenario(given) == Path(given)
    with pytest.raises(data.UnknownExample, match=r"^nope: no shipped scenario .*\(shipped: cruise, deploy,"):
        data.resolve_scenario("nope")


def test_the_data_are_found_from_any_directory(tmp_path):
    code = ("from protocols import data; from sitl.scenario import load_scenario; "
            "print(load_scenario('deploy').source); print(data.dialect_xml())")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    scenario, xml = run.stdout.splitlines()
    assert Path(scenario) == data.example_dir("scenarios") / "deploy.toml" and Path(xml).is_file()


@pytest.mark.parametrize("path, problem", [
    ("missing.toml", "file not found"),
    (".", "is a directory, not a file"),
])
def test_read_text_says_why_a_file_cannot_be_read(tmp_path, path, problem):
    with pytest.raises(data.UnreadableFile, match=f"^{tmp_path / path}: {problem}$"):
        data.read_text(tmp_path / path)


def test_read_text_refuses_text_that_is_not_utf8(tmp_path):
    (tmp_path / "latin1.yaml").write_bytes("name: café\n".encode("latin-1"))
    with pytest.raises(data.UnreadableFile, match="not UTF-8 text: byte 0xe9 at offset 9$"):
        data.read_text(tmp_path / "latin1.yaml")
