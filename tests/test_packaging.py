"""Every third-party module the package (and its tests) imports is a declared dependency (issue 11)."""

import ast
import configparser
import importlib
import importlib.metadata
import re
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
# Imported under another name than their distribution's, when not installed here (optional extras)
NOT_INSTALLED = {"ray": "ray"}


def _normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> dict[str, set[str]]:
    """section ("install_requires" or an extra) -> normalised distribution names."""
    parser = configparser.ConfigParser()
    parser.read(ROOT / "setup.cfg")

    def names(text: str) -> set[str]:
        lines = [line.strip() for line in text.splitlines()]
        return {_normalize(Requirement(line).name) for line in lines if line and not line.startswith("#")}

    declared = {"install_requires": names(parser["options"]["install_requires"])}
    for extra, text in parser["options.extras_require"].items():
        declared[extra] = names(text)
    return declared


def _imported_modules(folder: Path) -> set[str]:
    modules = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules.add(node.module.split(".")[0])
    return {module for module in modules if module not in sys.stdlib_module_names}


def _distributions(module: str) -> set[str]:
    found = importlib.metadata.packages_distributions().get(module)
    if found:
        return {_normalize(name) for name in found}
    if module in NOT_INSTALLED:
        return {NOT_INSTALLED[module]}
    raise AssertionError(f"{module} is imported but not installed: which distribution provides it?")


@pytest.mark.parametrize(
    ("folder", "sections", "own"),
    [
        ("sb3_bae", ("install_requires", "cluster"), {"sb3_bae"}),
        ("tests", ("install_requires", "dev"), {"sb3_bae"}),
    ],
)
def test_every_import_is_declared(folder, sections, own):
    declared = _declared()
    allowed = set().union(*(declared[section] for section in sections))
    missing = {}
    # Modules of the folder itself (tests import helpers from conftest and from one another).
    own = own | {path.stem for path in (ROOT / folder).glob("*.py")}
    for module in sorted(_imported_modules(ROOT / folder) - own):
        distributions = _distributions(module)
        if not distributions & allowed:
            missing[module] = sorted(distributions)
    assert not missing, f"imported by {folder}/ but not declared in setup.cfg {sections}: {missing}"


def test_the_zoo_entry_points_import():
    # rl_zoo3.enjoy imports requests, which rl_zoo3 does not declare: a fresh environment lacked it
    importlib.import_module("rl_zoo3.enjoy")
    importlib.import_module("rl_zoo3.train")
    assert "requests" in _declared()["install_requires"]
