"""The package's shape: imports flow with the data (capture -> ops -> body -> hull -> fitting -> output -> pipeline
-> CLI) and never back up or in a circle; modules stay small; the project speaks of itself, not of its
development rounds."""

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# lower layers never import higher ones; a module may import its own layer's and any lower layer's
LAYERS = [
    ("warpfit", "warpfit.errors", "warpfit.runtime", "warpfit.validate", "warpfit.fileio", "warpfit.metrics",
     "warpfit.memory", "warpfit.kernels"),
    ("warpfit.capture",),
    ("warpfit.ops",),
    ("warpfit.body",),
    ("warpfit.hull",),
    ("warpfit.fitting",),
    ("warpfit.output",),
    ("warpfit.pipeline",),
    ("warpfit.synth",),
    ("warpfit.commands", "warpfit.cli", "warpfit.__main__"),
]
MAX_LINES = 500  # a module a reader can hold in mind; kernels/ holds whole kernel families and is exempt


def _modules() -> dict:
    """module name -> source path, for every module of the package (kernels/ installed as warpfit.kernels)."""
    out = {}
    for p in sorted((ROOT / "warpfit").rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    for p in sorted((ROOT / "kernels").glob("*.py")):
        out["warpfit.kernels" + ("" if p.stem == "__init__" else "." + p.stem)] = p
    return out


def _imports(name: str, path: Path, modules: dict) -> set:
    """The package modules ``name`` imports (at any depth of its code), resolved to module names."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            # ``from pkg import sub`` imports the submodule; ``from mod import name`` the module
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _layer(name: str) -> int:
    best = None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and (best is None or len(p) > len(best[1])):
                best = (i, p)
    assert best is not None, f"{name}: no layer (add it to LAYERS)"
    return best[0]


def _upward(graph: dict) -> list:
    return sorted(f"{a} -> {b}" for a, deps in graph.items() for b in deps
                  if b != "warpfit" and _layer(b) > _layer(a))


def _cycle(graph: dict):
    """One import cycle as a list of modules, or None."""
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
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


@pytest.fixture(scope="module")
def graph():
    modules = _modules()
    # the package's own __init__ exports lazily (importlib by name): its static imports are errors only
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_imports_never_run_back_up_the_data_flow(graph):
    assert _upward(graph) == []
    # negative control: a capture module that imported the pipeline would be caught
    assert _upward({"warpfit.capture.folder": {"warpfit.pipeline.run"}}) == [
        "warpfit.capture.folder -> warpfit.pipeline.run"]


def test_no_import_cycle(graph):
    assert _cycle(graph) is None
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]  # negative control


def test_modules_stay_small():
    big = []
    paths = [p for n, p in _modules().items() if not n.startswith("warpfit.kernels")]
    paths += sorted((ROOT / "tests").glob("*.py")) + sorted((ROOT / "bench").rglob("*.py"))
    for path in paths:
        n = len(path.read_text().splitlines())
        if n > MAX_LINES:
            big.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert big == []


# "session 12", and the short forms of result files and folders ("..._s18.json", "h200_s17/")
DEVELOPMENT_ROUND = re.compile(r"(?i)\bsessions?[ -]\d+|_s\d{1,2}(?=[_./]|\b)")


def _tracked_text_files():
    try:
        names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    for n in names:
        p = ROOT / n
        if p == Path(__file__).resolve():  # its negative controls name what it looks for
            continue
        if p.suffix in {".py", ".md", ".sh", ".toml", ".txt", ".json", ".yml", ".cfg"} or n == ".ci/run":
            if p.is_file():
                yield n, p


def test_the_project_speaks_of_itself_not_of_development_rounds():
    hits = []
    for n, p in _tracked_text_files():
        for m in DEVELOPMENT_ROUND.finditer(n):
            hits.append(f"{n}: file name ({m.group(0)})")
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            m = DEVELOPMENT_ROUND.search(line)
            if m:
                hits.append(f"{n}:{i}: {m.group(0)!r}")
    assert hits == []
    # negative controls: the phrasings that used to be written
    for text in ("measured in session 12", "Session 8, 2-core CPU", "accuracy_cpu_clean8_s18.json",
                 "bench/results/h200_s17/", "before session-13 tracking"):
        assert DEVELOPMENT_ROUND.search(text), text
    for text in ("seeds 1001-1005", "8 x 1004", "s = 0.5", "s0 = is_site(q)", "--shape-stride S", "sessions of capture"):
        assert not DEVELOPMENT_ROUND.search(text), text
