"""The package's layers are acyclic and ordered.

No module imports (at module level or inside a function) one that imports it back, directly or through
others; and imports run one way between the layers: ``pneuid.lti`` < ``pneuid.control`` <
``pneuid.analysis`` < ``pneuid.tuning``, ``pneuid.runtime`` below both ``pneuid.identify`` and
``pneuid.sim`` (which meet only there), and no library module imports the command line."""

from __future__ import annotations

import ast
from pathlib import Path

import pneuid

ROOT = Path(pneuid.__file__).resolve().parent


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, name: str, modules: set[str]) -> set[str]:
    """pneuid modules imported anywhere in the file (TYPE_CHECKING-only imports excluded: they never run)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            # ``from pkg import sub`` imports the submodule; only names that are not modules bind the package itself
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name and t != "pneuid":
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    mods = set(files)
    return {m: _imports(p, m, mods) for m, p in files.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


# lower layers never import higher ones
ORDER = ("pneuid.lti", "pneuid.control", "pneuid.analysis", "pneuid.tuning")
# the compiled-function machinery that identification and simulation share
RUNTIME = "pneuid.runtime"
RUNTIME_USERS = ("pneuid.identify", "pneuid.sim")
# (lower, higher) pairs besides ORDER: the controllers are given to the simulator, not the reverse
BELOW = tuple((ORDER[i], ORDER[j]) for i in range(len(ORDER)) for j in range(i + 1, len(ORDER))) + (
    (RUNTIME, "pneuid.identify"),
    (RUNTIME, "pneuid.sim"),
    ("pneuid.lti", "pneuid.sim"),
    ("pneuid.control", "pneuid.sim"),
)
# what the dependency-free layer may import from pneuid
LTI_ALLOWED = {"pneuid.errors"}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _is_cli(module: str) -> bool:
    """A command-line module: ``pneuid.cli`` (module or package) and the ``cli`` / ``*_cli`` modules of the commands."""
    last = module.rpartition(".")[2]
    return _in(module, "pneuid.cli") or last == "cli" or last.endswith("_cli")


def _violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import that runs against the layer order, as "importer -> imported: rule"."""
    out: list[str] = []
    for src in sorted(graph):
        for dst in sorted(graph[src]):
            for low, high in BELOW:
                if _in(src, low) and _in(dst, high):
                    out.append(f"{src} -> {dst}: {low} is below {high}")
            if _in(src, "pneuid.lti") and dst not in LTI_ALLOWED:
                out.append(f"{src} -> {dst}: pneuid.lti imports nothing from pneuid but {sorted(LTI_ALLOWED)}")
            for a, b in (RUNTIME_USERS, RUNTIME_USERS[::-1]):
                if _in(src, a) and _in(dst, b) and not _is_cli(src):
                    out.append(f"{src} -> {dst}: {a} and {b} share only {RUNTIME} and the layers below")
            if _is_cli(dst) and not _is_cli(src):
                out.append(f"{src} -> {dst}: only the command line imports the command line")
    return out


def test_the_checker_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_imports_inside_functions_count_and_type_checking_ones_do_not(tmp_path: Path) -> None:
    src = tmp_path / "mod.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "import pneuid.errors\n"
        "if TYPE_CHECKING:\n"
        "    from pneuid.tuning import tuner\n"
        "def f():\n"
        "    from pneuid.analysis.frequency import margins\n"
        "    return margins\n",
        encoding="utf-8",
    )
    mods = set(_graph())
    assert _imports(src, "pneuid.lti", mods) == {"pneuid.errors", "pneuid.analysis.frequency"}


def test_the_checker_finds_each_backwards_import() -> None:
    graph = {
        "pneuid.lti": {"pneuid.errors"},
        "pneuid.control.blocks": {"pneuid.lti"},
        "pneuid.analysis.frequency": {"pneuid.control.blocks", "pneuid.lti"},
        "pneuid.tuning.model": {"pneuid.analysis.frequency"},
        "pneuid.runtime.compile": set(),
        "pneuid.sim.simulator": {"pneuid.runtime.compile"},
        "pneuid.identify.chamber": {"pneuid.runtime.compile"},
        "pneuid.cli": {"pneuid.tuning.model", "pneuid.sim.simulator"},
        "pneuid.tuning.cli": {"pneuid.cli"},
    }
    assert _violations(graph) == []
    backwards = {
        ("pneuid.lti", "pneuid.control.blocks"): "pneuid.lti is below pneuid.control",
        ("pneuid.control.blocks", "pneuid.analysis.frequency"): "pneuid.control is below pneuid.analysis",
        ("pneuid.analysis.frequency", "pneuid.tuning.model"): "pneuid.analysis is below pneuid.tuning",
        ("pneuid.control.blocks", "pneuid.tuning.model"): "pneuid.control is below pneuid.tuning",
        ("pneuid.runtime.compile", "pneuid.sim.simulator"): "pneuid.runtime is below pneuid.sim",
        ("pneuid.runtime.compile", "pneuid.identify.chamber"): "pneuid.runtime is below pneuid.identify",
        ("pneuid.control.blocks", "pneuid.sim.simulator"): "pneuid.control is below pneuid.sim",
        ("pneuid.identify.chamber", "pneuid.sim.simulator"): "share only pneuid.runtime",
        ("pneuid.sim.simulator", "pneuid.identify.chamber"): "share only pneuid.runtime",
        ("pneuid.tuning.model", "pneuid.cli"): "only the command line imports the command line",
        ("pneuid.sim.simulator", "pneuid.cli.tune"): "only the command line imports the command line",
    }
    for (src, dst), rule in backwards.items():
        bad = {k: set(v) for k, v in graph.items()}
        bad.setdefault(src, set()).add(dst)
        found = _violations(bad)
        assert len(found) >= 1, (src, dst)
        assert all(f.startswith(f"{src} -> {dst}: ") for f in found), found
        assert any(rule in f for f in found), (rule, found)


def test_the_checker_finds_a_backwards_import_added_to_the_package() -> None:
    graph = _graph()
    graph["pneuid.control.blocks"] = graph["pneuid.control.blocks"] | {"pneuid.analysis.stability"}
    assert _violations(graph) == [
        "pneuid.control.blocks -> pneuid.analysis.stability: pneuid.control is below pneuid.analysis"
    ]


def test_no_import_cycles() -> None:
    assert _cycles(_graph()) == []


def test_imports_follow_the_layer_order() -> None:
    graph = _graph()
    for pkg in {p for pair in BELOW for p in pair}:
        assert pkg in graph, f"{pkg} is gone: the layer rules name it"
    assert _violations(graph) == []


# modules split out of one file, or stacked on each other: each imports only those before it (its TYPE_CHECKING
# imports aside)
SPLITS = (
    ("pneuid.tuning.nlp", "pneuid.tuning.verify", ("pneuid.tuning.pressure", "pneuid.tuning.position"),
     "pneuid.tuning.tuner"),
    # the DAQ readers sit below the run loader, which applies them; the inspection sits above it
    ("pneuid.errors", "pneuid.daq.units", "pneuid.daq.readers", "pneuid.daq.channels", "pneuid.data",
     "pneuid.daq.inspect"),
    ("pneuid.sim.freqresp.excitation", "pneuid.sim.freqresp.estimation", "pneuid.sim.freqresp.crossings",
     "pneuid.sim.freqresp.plots", "pneuid.sim.freqresp.result", "pneuid.sim.freqresp.experiment",
     "pneuid.sim.freqresp"),
)


def _split_violations(graph: dict[str, set[str]], chain: tuple) -> list[str]:
    """Imports against the order of ``chain`` (a tuple inside it: modules of one rank, which do not import each other)."""
    rank = {m: i for i, step in enumerate(chain) for m in (step if isinstance(step, tuple) else (step,))}
    return [f"{src} -> {dst}" for src in sorted(rank) for dst in sorted(graph.get(src, ()))
            if dst in rank and rank[dst] >= rank[src]]


def test_split_modules_import_one_way() -> None:
    graph = _graph()
    for chain in SPLITS:
        for step in chain:
            for m in step if isinstance(step, tuple) else (step,):
                assert m in graph, f"{m} is gone: the split's order names it"
        assert _split_violations(graph, chain) == []
    bad = {k: set(v) for k, v in graph.items()}
    bad["pneuid.tuning.pressure"].add("pneuid.tuning.position")
    bad["pneuid.tuning.nlp"].add("pneuid.tuning.verify")
    assert _split_violations(bad, SPLITS[0]) == ["pneuid.tuning.nlp -> pneuid.tuning.verify",
                                                 "pneuid.tuning.pressure -> pneuid.tuning.position"]
