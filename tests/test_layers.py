"""Layering: which edgeflow packages may import which (DEVELOPING.md "Layout").

``core`` is the bottom layer: it imports only itself (and the standard library or third-party
packages). The stage frame ``edgeflow.stage`` sits above ``core``, ``tracking`` and ``remote``, so
``remote`` must not import it (nor the stage table ``edgeflow.pipeline``, which imports it).
Imports are read with ``ast``: at module load and inside functions alike, relative ones resolved,
and modules named in strings (``"edgeflow.x:fn"`` workers, ``import_module("edgeflow.x")``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
_NAMED = re.compile(r"^(edgeflow(?:\.\w+)+)(?::\w+)?$")


def _module_of(f: Path, src: Path) -> str:
    parts = list(f.relative_to(src).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def edgeflow_imports(f: Path, src: Path = SRC) -> set[str]:
    """Every ``edgeflow…`` module that file ``f`` (under ``src``) imports or names as a module string."""
    module = _module_of(f, src)
    package = module if f.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found.add(base)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _NAMED.match(node.value)
            if m:
                found.add(m.group(1))
    return {m for m in found if m == "edgeflow" or m.startswith("edgeflow.")}


def _files(package: str) -> list[Path]:
    return sorted(SRC.joinpath(*package.split(".")).rglob("*.py"))


def _offenders(package: str, allowed) -> list[str]:
    return sorted(
        f"{f.relative_to(SRC)} imports {imp}"
        for f in _files(package)
        for imp in edgeflow_imports(f)
        if not allowed(imp)
    )


def test_core_imports_only_core():
    def allowed(imp: str) -> bool:
        return imp == "edgeflow.core" or imp.startswith("edgeflow.core.")

    assert _files("edgeflow.core"), "no edgeflow.core sources found"
    offenders = _offenders("edgeflow.core", allowed)
    assert not offenders, "core is the bottom layer; move the code up or the dependency down: " + "; ".join(
        offenders
    )


@pytest.mark.parametrize("upper", ["edgeflow.stage", "edgeflow.pipeline"])
def test_remote_does_not_import_the_stage_frame_or_the_table(upper):
    offenders = _offenders("edgeflow.remote", lambda imp: imp != upper and not imp.startswith(upper + "."))
    assert not offenders, f"{upper} imports edgeflow.remote; the reverse would be a cycle: {offenders}"


def test_the_import_reader_sees_lazy_relative_and_named_imports(tmp_path):
    # The rule is only as good as the reader: a lazy, a relative and a by-name import all count.
    pkg = tmp_path / "edgeflow" / "core"
    pkg.mkdir(parents=True)
    f = pkg / "x.py"
    f.write_text(
        "from . import config\n"
        "def g():\n"
        "    from edgeflow.tracking import stage_run\n"
        "    from ..remote import dispatch\n"
        "    return 'edgeflow.engines:load_engine_policy'\n"
    )
    assert edgeflow_imports(f, tmp_path) == {
        "edgeflow.core",
        "edgeflow.tracking",
        "edgeflow.remote",
        "edgeflow.engines",
    }


# Package pairs that import each other directly, with why. Any other such pair fails. (Longer loops
# remain through the stage frame: an area's stage runs under ``edgeflow.stage``, which records it with
# ``tracking``, whose model logging loads ``training``'s and ``engines``' models lazily.)
KNOWN_MUTUAL = {
    # remote.dispatch records a device run in MLflow (tracking.stage_run); tracking's
    # `edgeflow model fetch --host` sends a registered model to a device over remote's ssh client.
    frozenset({"remote", "tracking"}),
}


def package_graph(src: Path = SRC) -> dict[str, set[str]]:
    """Top-level edgeflow package (or module: ``stage``, ``pipeline``, ``cli``) → those it imports
    (names that are not modules, such as MLflow tag keys ``"edgeflow.digest"``, are left out)."""
    root = src / "edgeflow"
    tops = {f.relative_to(root).parts[0].removesuffix(".py") for f in root.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for f in sorted(root.rglob("*.py")):
        a = f.relative_to(root).parts[0].removesuffix(".py")
        graph.setdefault(a, set())
        for imp in edgeflow_imports(f, src):
            b = imp.split(".")[1] if "." in imp else None
            if b in tops and b != a:
                graph[a].add(b)
    return graph


def mutual_imports(graph: dict[str, set[str]]) -> set[frozenset[str]]:
    return {frozenset({a, b}) for a in graph for b in graph[a] if a in graph.get(b, set())}


def test_no_two_packages_import_each_other():
    pairs = mutual_imports(package_graph()) - KNOWN_MUTUAL
    assert not pairs, "packages that import each other (move the shared code down a layer): " + "; ".join(
        " <-> ".join(sorted(p)) for p in sorted(pairs, key=sorted)
    )


def test_the_pair_finder_finds_a_pair():
    assert mutual_imports({"a": {"b"}, "b": {"a", "c"}, "c": set()}) == {frozenset({"a", "b"})}
