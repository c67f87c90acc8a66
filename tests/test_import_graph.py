"""The import graph of ``misc``, imports inside functions counted: no cycle, and the role
packages form layers (misc/__init__.py names them): a module imports its own layer and the
ones below it, never one above."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def import_graph():
    """module -> the misc modules it imports anywhere (module level or in a function)."""
    modules = {_module_name(p): p for p in (ROOT / "misc").rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        deps = set()
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in modules:
                    t = t.rsplit(".", 1)[0] if "." in t else ""
                if t and t != name and not name.startswith(t + ".") and t != "misc":
                    deps.add(t)
        graph[name] = deps
    return graph


def find_cycle(graph):
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_misc_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_the_graph_sees_function_level_imports():
    g = import_graph()
    assert "misc.configuration.engines" in g["misc.run.train"]          # imported inside train()
    assert "misc.lean.trainer" in g["misc.lean.engine"]  # inside LeanEngine.train()
    assert "misc.run.checkpoint" in g["misc.run.runs"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


# ----------------------------------------------------------------------------- layers
#: the layers, top first: a module may import its own layer and the layers below it
LAYERS = (
    ("misc.commands", "misc.pretrained"),  # the command line; the shipped agents it reads
    ("misc.paper",),                       # analyses, plots, sweeps, statistics, tables
    ("misc.lean", "misc.sb3"),             # the engines (never each other)
    ("misc.run",),                         # what every engine shares
    ("misc.configuration",),               # config, modes, engine registry, plan
    ("misc.rewards",),                     # intrinsic rewards and their registry
    ("misc.estimators",),                  # MINE, objectives, returns, PER, normalisers
    ("misc.core",),                        # presets, file I/O
)
#: the engines' packages (misc.configuration.engines names them; each is one folder)
ENGINE_PACKAGES = LAYERS[2]
#: (module, imported module) pairs allowed to run upward, each with its reason: none
UPWARD_ALLOWED: dict = {}


def _within(module: str, packages) -> str:
    return next((p for p in packages if module == p or module.startswith(p + ".")), "")


def layer_of(module: str) -> int:
    """The index of ``module``'s layer in :data:`LAYERS` (0 is the top); -1 for none."""
    return next((i for i, layer in enumerate(LAYERS) if _within(module, layer)), -1)


def test_every_module_sits_in_a_layer():
    loose = sorted(m for m in import_graph() if m != "misc" and layer_of(m) < 0)
    assert not loose, f"add their packages to LAYERS: {loose}"


def test_no_import_runs_up_a_layer():
    upward = sorted((m, d) for m, deps in import_graph().items() for d in deps
                    if layer_of(d) < layer_of(m) and (m, d) not in UPWARD_ALLOWED)
    assert not upward, "\n".join(f"{m} ({'/'.join(LAYERS[layer_of(m)])}) imports {d} "
                                  f"({'/'.join(LAYERS[layer_of(d)])})" for m, d in upward)


def test_the_root_package_imports_nothing_of_its_own():
    """misc/__init__.py names old paths and their homes; it imports none of them itself."""
    assert import_graph()["misc"] == set()


def test_the_layer_check_sees_an_upward_import():
    assert layer_of("misc.run.train") > layer_of("misc.sb3.trainer") > layer_of("misc.paper.plot")
    assert layer_of("misc.core.presets") == len(LAYERS) - 1 and layer_of("misc") == -1


def test_no_engine_imports_another():
    """misc.lean.* and misc.sb3.* never import each other: what both need lives below
    them (misc.configuration.plan, misc.run.intrinsic, misc.run.envs, ...), and the trainer
    and the loader reach an engine only through misc.configuration.engines."""
    bad = sorted((m, d) for m, deps in import_graph().items() for d in deps
                 if _within(m, ENGINE_PACKAGES) and _within(d, ENGINE_PACKAGES)
                 and _within(m, ENGINE_PACKAGES) != _within(d, ENGINE_PACKAGES))
    assert not bad, bad
