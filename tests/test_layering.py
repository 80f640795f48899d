"""The house's floors and its one name.

common imports nothing of fleetbench; scenarios nothing of algorithms, bench or analysis;
algorithms nothing of bench or analysis; analysis nothing of bench, scenarios or algorithms (it
reads run directories). No module imports another in a circle, at module level or inside a
function; no package reaches for another package's private names; and every import of the suite
goes through the one installed name, ``fleetbench``."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PACKAGES = ("common", "scenarios", "algorithms", "bench", "analysis")
FORBIDDEN = {"common": {"scenarios", "algorithms", "bench", "analysis"},
             "scenarios": {"algorithms", "bench", "analysis"},
             "algorithms": {"bench", "analysis"},
             "analysis": {"bench", "scenarios", "algorithms"}}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["fleetbench", *parts])


def _sources() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if "testbed_shim" not in p.parts and "export_template" not in p.parts}


def _imported(path: Path, module: str) -> list[tuple[str, list[str]]]:
    """(module imported, names imported from it) for every import of ``path``, at any depth, with
    relative imports resolved."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((target, [a.name for a in node.names]))
    return out


def _package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "fleetbench" and parts[1] in PACKAGES else None


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_imports(package):
    bad = {}
    for module, path in _sources().items():
        if _package_of(module) != package:
            continue
        hits = sorted({_package_of(t) for t, _ in _imported(path, module)} & FORBIDDEN[package])
        if hits:
            bad[str(path.relative_to(ROOT))] = hits
    assert not bad, bad


def test_no_import_circles():
    """A circle hidden behind a function-level import is still a circle: modules that need each
    other are one job split in two, or two jobs with a third that both need."""
    sources = _sources()
    graph = {m: set() for m in sources}
    for module, path in sources.items():
        for target, names in _imported(path, module):
            for cand in [target] + [f"{target}.{n}" for n in names]:
                if cand in sources and cand != module and not module.startswith(cand + "."):
                    graph[module].add(cand)
    state: dict[str, int] = {}
    circles = []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if n.startswith(m + ".") or m.startswith(n + "."):
                continue  # a package and its own modules
            if state.get(n) == 1:
                circles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not circles, "\n".join(" -> ".join(c) for c in circles)


def test_no_private_names_across_packages():
    bad = []
    for module, path in _sources().items():
        own = _package_of(module)
        for target, names in _imported(path, module):
            other = _package_of(target)
            if other and other != own:
                private = [n for n in names if n.startswith("_")] + [p for p in target.split(".") if p.startswith("_")
                                                                     and p != "__init__"]
                if private:
                    bad.append(f"{path.relative_to(ROOT)}: {target} {private}")
    assert not bad, bad


def test_one_installed_name():
    """Every import of the suite, in the packages, the tests and the examples, is ``fleetbench.*``:
    the old top-level names are not installed, so an import of one would work only from the
    repository's root and would load a second copy of the registries."""
    bad = []
    files = [p for d in (*PACKAGES, "tests", "examples", "fleetbench") for p in (ROOT / d).rglob("*.py")]
    for path in files:
        if "testbed_shim" in path.parts or "export_template" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and not node.level and node.module else [])
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n.split(".")[0] in PACKAGES]
    assert not bad, bad


def test_old_top_level_names_are_not_installed(tmp_path):
    code = ("import importlib.util, json; "
            f"print(json.dumps([n for n in {list(PACKAGES)!r} if importlib.util.find_spec(n) is not None]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]", p.stdout


def test_the_wheel_lists_every_package():
    """pyproject.toml lists the packages explicitly (the package-dir mapping): an editable install
    finds a subpackage that is not listed through its folder, a wheel leaves it out."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"fleetbench"} | {_module_name(p.parent / "__init__.py") for pkg in PACKAGES for p in (ROOT / pkg).rglob("__init__.py")
                              if "testbed_shim" not in p.parts}
    assert found == listed, (sorted(found - listed), sorted(listed - found))
