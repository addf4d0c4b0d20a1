"""The package's modules import each other without a circle (module-level and function-level imports alike)."""

import ast
import importlib
from pathlib import Path

import pytest

import sb3_bae

PACKAGE = Path(sb3_bae.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports, a ``from package import name`` counting as the submodule if one exists."""
    own = _module_name(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        found.update(name for name in names if name in modules and name != own)
    return found


def _graph() -> dict[str, set[str]]:
    paths = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    modules = set(paths)
    graph = {name: _imports(path, modules) for name, path in paths.items()}
    # Importing a submodule runs its parents' __init__ first, but a parent is not a dependency of its own code
    for name, targets in graph.items():
        targets.difference_update(parent for parent in modules if name.startswith(parent + "."))
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == 1:
                return [*stack[stack.index(target) :], target]
            if target not in state and (found := visit(target)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle():
    graph = _graph()
    assert "sb3_bae.experiments.results" in graph and graph["sb3_bae.experiments.suite"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_leaf_modules_import_nothing_of_the_package():
    graph = _graph()
    assert graph["sb3_bae.experiments.results"] == set()
    assert graph["sb3_bae.experiments.settings"] == set()


def test_model_classes_import_from_the_dynamics_package():
    # The user guide names the models by class: each comes from its own module, on first use
    from sb3_bae.dynamics import DYNAMICS_MODELS, EnsembleDynamics, SVGPDynamics
    from sb3_bae.dynamics.ensemble import EnsembleDynamics as FromModule

    assert EnsembleDynamics is FromModule and SVGPDynamics.__name__ == "SVGPDynamics"
    for module_name, class_name in DYNAMICS_MODELS.values():
        assert getattr(importlib.import_module("sb3_bae.dynamics"), class_name).__module__ == module_name
    with pytest.raises(AttributeError, match="NoSuchDynamics"):
        getattr(importlib.import_module("sb3_bae.dynamics"), "NoSuchDynamics")  # noqa: B009
