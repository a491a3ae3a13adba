"""The one-way dependencies between the packages (README, Processes and topics), checked on every import
statement of every package."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("interfaces", "sim_plant", "flight", "ground", "replay")
ALLOWED = {
    "interfaces": set(),
    "sim_plant": {"interfaces"},
    "flight": {"interfaces"},
    "ground": {"interfaces", "flight"},
    "replay": {"interfaces", "flight"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_design_allows(package):
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        used = _imports(path) & set(PACKAGES) - {package}
        if used - ALLOWED[package]:
            bad.append(f"{path.relative_to(REPO)} imports {sorted(used - ALLOWED[package])}")
    assert not bad, "\n".join(bad)
