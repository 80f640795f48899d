"""The house's floors: common imports nothing of fleetbench; scenarios nothing of algorithms, bench or
analysis; algorithms nothing of bench or analysis; analysis nothing of bench (it reads run directories)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
FORBIDDEN = {"common": {"scenarios", "algorithms", "bench", "analysis"},
             "scenarios": {"algorithms", "bench", "analysis"},
             "algorithms": {"bench", "analysis"},
             "analysis": {"bench"}}


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_upward_imports(package):
    bad = {str(p.relative_to(ROOT)): sorted(_imports(p) & FORBIDDEN[package])
           for p in (ROOT / package).rglob("*.py")}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad
