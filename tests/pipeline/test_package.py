"""The package's import graph: no module imports itself through others, and importing
every module starts no JAX backend (so a command line can still set XLA's flags,
devices.use_all_cores, after its imports)."""

import ast
import subprocess
import sys
from pathlib import Path

import jaxtrust

ROOT = Path(jaxtrust.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    """module -> the jaxtrust modules it imports anywhere in its text (also inside
    functions), `from pkg import name` counted as pkg.name where that is a module."""
    mods = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {}
    for name, path in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in mods}
            elif (
                isinstance(node, ast.ImportFrom)
                and node.module in mods
                and not node.level
            ):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    deps.add(sub if sub in mods else node.module)
        graph[name] = {d for d in deps if d != name and not name.startswith(d + ".")}
    return graph


def _cycle(graph):
    """One import cycle as a list of modules, or None."""
    state = {}

    def visit(m, stack):
        state[m] = "open"
        for d in sorted(graph.get(m, ())):
            if state.get(d) == "open":
                return stack[stack.index(d) :] + [d]
            if d not in state:
                found = visit(d, stack + [d])
                if found:
                    return found
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m, [m])
            if found:
                return found
    return None


def test_cycle_finder_finds_a_planted_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [
        "a",
        "b",
        "c",
        "a",
    ]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycle_in_the_package():
    graph = _graph()
    assert "jaxtrust.trust.inference" in graph["jaxtrust.pipeline.stages"]
    assert _cycle(graph) is None


def test_importing_every_module_starts_no_jax_backend():
    code = (
        "import importlib, pkgutil, jaxtrust\n"
        "for m in pkgutil.walk_packages(jaxtrust.__path__, 'jaxtrust.'):\n"
        "    if not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "from jaxtrust.rl.devices import _backends_ready\n"
        "print(_backends_ready())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout.split()
    assert out == ["False"]
