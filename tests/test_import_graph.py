"""The run layer has no import cycle, counting imports inside functions too: each module of
``misc`` may depend on the ones below it, never on one that depends on it."""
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


# ------------------------------------------------------------------ layers and engines
#: the engines' packages (misc.configuration.engines names them; each is one folder)
ENGINE_PACKAGES = ("misc.lean", "misc.sb3")
#: the layers below the run: they never import the run's modules or an engine
LOWER_LAYERS = ("misc.rewards", "misc.estimators.mine", "misc.estimators.objective", "misc.core.presets", "misc.estimators.normalizer")
UPPER_LAYERS = ("misc.configuration.config", "misc.run.checkpoint", "misc.run.intrinsic", "misc.run.train", "misc.configuration.plan",
                "misc.configuration.engines", "misc.run.runs", "misc.run.rundir", "misc.commands.cli") + ENGINE_PACKAGES


def _within(module: str, packages) -> str:
    return next((p for p in packages if module == p or module.startswith(p + ".")), "")


def test_no_engine_imports_another():
    """misc.lean.* and misc.sb3.* never import each other: what both need lives below
    them (misc.configuration.plan, misc.run.intrinsic, misc.run.envs, ...), and the trainer and the loader reach
    an engine only through misc.configuration.engines."""
    bad = sorted((m, d) for m, deps in import_graph().items() for d in deps
                 if _within(m, ENGINE_PACKAGES) and _within(d, ENGINE_PACKAGES)
                 and _within(m, ENGINE_PACKAGES) != _within(d, ENGINE_PACKAGES))
    assert not bad, bad


def test_lower_layers_do_not_import_upward():
    """Rewards, the MI estimator, objectives, presets and the normaliser never import the
    config, checkpoints, the run's modules or an engine."""
    bad = sorted((m, d) for m, deps in import_graph().items() for d in deps
                 if _within(m, LOWER_LAYERS) and _within(d, UPPER_LAYERS))
    assert not bad, bad


def test_config_and_the_registry_import_no_engine():
    """misc.configuration.config keeps the config and its generic rules: an engine's settings are its
    own (engine.configure); misc.configuration.engines names the built-in engines by module path."""
    g = import_graph()
    for module in ("misc.configuration.config", "misc.configuration.engines", "misc.configuration.plan", "misc.run.runs", "misc.run.rundir",
                   "misc.run.intrinsic", "misc.run.train"):
        engines = sorted(d for d in g[module] if _within(d, ENGINE_PACKAGES))
        if module == "misc.run.train":  # only the old names of the SB3 loop (module __getattr__)
            engines = [d for d in engines if d not in ("misc.sb3", "misc.sb3.trainer")]
        assert not engines, (module, engines)
