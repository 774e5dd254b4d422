"""The package's import graph: no circle, and no import that runs back up the pipeline.

Every module of drake_riskview sits in one stage of the pipeline (scene → mapping → risk →
planning → NBV → loop → report → evaluation, with the common pieces before all of them and
the command line after); a module may import from its own stage or an earlier one, never a
later one, and no chain of imports (top-level or inside a function) comes back to where it
started. A new module must be given a stage here; README's stage table lists the same ones.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "drake_riskview"

# stage -> the modules (dotted, relative to the package; a subpackage by its name covers its modules)
STAGES = [
    ("common", ["errors", "atomic", "checks", "console", "threads", "interrupts", "grid", "config",
                "resources", "camera", "paths", "status", "runfolder"]),
    ("scene", ["scenes", "robot", "groundtruth", "sensing"]),
    ("mapping", ["splat_formats", "splats", "render_dense", "composite_cpu", "render", "fisher", "mapping", "observed",
                 "metrics_image"]),
    ("risk", ["avar", "risk_field", "risk_local"]),
    ("planning", ["planning", "exploration"]),
    ("nbv", ["eig", "coverage", "sampling", "view_search", "nbv"]),
    ("loop", ["protocol", "cores", "supervisor", "base_motion", "metrics", "figures", "viz", "systems",
              "loop"]),
    ("report", ["report", "ruler", "plan_map", "run"]),
    ("evaluation", ["evaluation"]),
    ("cli", ["cli"]),
]
STAGE_OF = {m: i for i, (_, mods) in enumerate(STAGES) for m in mods}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(parts) if parts else ""


def _imports(path: Path, name: str) -> set[str]:
    """The drake_riskview modules `path` imports anywhere in its body (dotted, relative)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = name.rsplit(".", 1)[0] if path.name != "__init__.py" else name
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)] if pkg else []
                mod = ".".join(base + ([node.module] if node.module else []))
                mods = [f"drake_riskview.{mod}" if mod else "drake_riskview"]
            else:
                mods = [node.module or ""]
            mods += [f"{mods[0]}.{a.name}" for a in node.names]
        else:
            continue
        for m in mods:
            if m.startswith("drake_riskview.") and _exists(m[len("drake_riskview."):]):
                out.add(m[len("drake_riskview."):])
    out.discard(name)
    return out


def _exists(mod: str) -> bool:
    p = PACKAGE.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def import_graph() -> dict[str, set[str]]:
    graph = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "models" in path.relative_to(PACKAGE).parts:
            continue
        name = _module_name(path)
        if name:
            graph[name] = _imports(path, name)
    return graph


def stage(mod: str) -> int:
    top = mod.split(".")[0]
    if top not in STAGE_OF:
        raise AssertionError(f"module {mod} has no stage: add it to tests/test_layers.py STAGES "
                             f"(and README's stage table)")
    return STAGE_OF[top]


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph` (module names, first repeated at the end), or None."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        colour[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if colour.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in colour and (found := visit(n)):
                return found
        stack.pop()
        colour[m] = 2
        return None

    for m in sorted(graph):
        if m not in colour and (found := visit(m)):
            return found
    return None


def test_every_module_has_a_stage():
    for mod in import_graph():
        stage(mod)


def test_no_import_runs_back_up_the_pipeline():
    names = [n for n, _ in STAGES]
    back = [f"{m} ({names[stage(m)]}) imports {d} ({names[stage(d)]})"
            for m, deps in sorted(import_graph().items()) for d in sorted(deps) if stage(d) > stage(m)]
    assert not back, "imports against the pipeline order:\n" + "\n".join(back)


def test_no_import_circle():
    cyc = _cycle(import_graph())
    assert cyc is None, "import circle: " + " -> ".join(cyc)


def test_the_checker_finds_a_circle_and_a_back_import():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
    assert stage("cli") > stage("evaluation.sweep") > stage("report") > stage("loop") > stage("nbv") \
        > stage("planning") > stage("risk_field") > stage("mapping") > stage("scenes") > stage("errors")


def _listed_modules(text: str) -> set[str]:
    """Module names written as `name.py`, `name` or `name/` (and `pkg/`: `a.py`, ... lists) in `text`."""
    import re

    return {m.rstrip("/").removesuffix(".py") for m in re.findall(r"`([a-z_]+(?:\.py|/)?)`", text)}


def test_the_readme_and_the_interfaces_list_every_module():
    root = PACKAGE.parent
    readme = (root / "README.md").read_text()
    table = readme[readme.index("| stage | module |"):readme.index("## Notebooks, benchmarks")]
    iface = (root / "docs" / "interfaces.md").read_text()
    layout = iface[iface.index("## Layout"):iface.index("## camera.py")]
    for where, text in (("README.md's stage table", table), ("docs/interfaces.md's Layout", layout)):
        listed = _listed_modules(text)
        missing = sorted(m for m in import_graph() if m.split(".")[-1] not in listed)
        assert not missing, f"{where} does not list {missing}"
