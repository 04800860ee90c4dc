"""The package's imports against its documented layers (docs/architecture.md): every import
of every module, inside functions too, and the transitive closure of each layer."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
DOC = ROOT / "docs" / "architecture.md"


def _layers() -> tuple[dict[str, str], dict[str, set[str]], dict[str, set[str]]]:
    """(module prefix → layer, layer → layers it may import, layer → extra modules)."""
    prefix: dict[str, str] = {}
    allowed: dict[str, set[str]] = {}
    extra: dict[str, set[str]] = {}
    for line in DOC.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[0] in ("layer", "") or set(cells[0]) <= {"-"}:
            continue
        layer, modules, may = cells
        for m in re.findall(r"`([\w.]+)`", modules):
            prefix[m] = layer
        names = re.sub(r"`[^`]*`|\([^)]*\)", "", may)
        allowed[layer] = {n.strip() for n in re.split(r",|\band\b", names)
                          if n.strip() and " " not in n.strip()} | {layer}
        extra[layer] = set(re.findall(r"`([\w.]+)`", may))
    return prefix, allowed, extra


PREFIX, ALLOWED, EXTRA = _layers()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted((SRC / "o2diag").rglob("*.py"))}


def _imports(name: str) -> set[str]:
    """The o2diag modules ``name`` imports anywhere in its source (a ``from`` import of a
    submodule counts as the submodule)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "o2diag":
                continue
            out.add(target)
            out |= {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "o2diag"}
    return {m for m in out if m in MODULES}


def _with_parents(name: str) -> set[str]:
    """A module and the packages Python runs first to import it."""
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts) + 1)}


GRAPH = {m: set().union(*(_with_parents(t) for t in _imports(m))) - {m} for m in MODULES}


def _layer(name: str) -> str:
    best = max((p for p in PREFIX if name == p or name.startswith(p + ".")), key=len,
               default=None)
    assert best is not None, f"{name}: in no layer of docs/architecture.md"
    return PREFIX[best]


def _closure(name: str) -> set[str]:
    seen: set[str] = set()
    todo = [name]
    while todo:
        for t in GRAPH[todo.pop()] - seen:
            seen.add(t)
            todo.append(t)
    return seen


def test_the_table_names_every_layer():
    assert {"basics", "faults", "sim", "io", "prep", "monitor", "jobs", "cli"} <= set(ALLOWED)
    assert ALLOWED["monitor"] >= {"basics", "faults", "prep", "narx"}
    assert "sim" not in ALLOWED["monitor"] and "io" not in ALLOWED["monitor"]
    assert "o2diag.monitor.config" in EXTRA["cli"]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_direct_imports_follow_the_layers(name):
    layer = _layer(name)
    wrong = sorted(t for t in GRAPH[name]
                   if _layer(t) not in ALLOWED[layer] and t not in EXTRA[layer]
                   and not any(t == e or e.startswith(t + ".") for e in EXTRA[layer]))
    assert not wrong, f"{name} ({layer}) imports {wrong}: not allowed by docs/architecture.md"


@pytest.mark.parametrize("layer", ["faults", "sim", "io", "prep", "select", "ident", "narx",
                                   "monitor", "report"])
def test_transitive_imports_follow_the_layers(layer):
    """What a layer pulls in through the layers it may import stays within what it may
    import: e.g. the monitor loads neither the simulator nor a file reader, by any path."""
    for name in (m for m in MODULES if _layer(m) == layer):
        wrong = sorted(t for t in _closure(name) if _layer(t) not in ALLOWED[layer])
        assert not wrong, f"{name} ({layer}) loads {wrong} transitively"


def test_importing_the_monitor_loads_no_simulator_nor_reader():
    code = ("import sys, pkgutil, importlib, o2diag.monitor as m\n"
            "for i in pkgutil.walk_packages(m.__path__, 'o2diag.monitor.'):\n"
            "    importlib.import_module(i.name)\n"
            "print(' '.join(sorted(n for n in sys.modules if n.startswith('o2diag.'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.split()
    assert any(n.startswith("o2diag.monitor.") for n in loaded)
    assert not [n for n in loaded if n.startswith(("o2diag.sim", "o2diag.io", "o2diag.jobs",
                                                   "o2diag.report"))], loaded
