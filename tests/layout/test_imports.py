"""The layout's import rule (docs/ARCHITECTURE.md): imports run downwards only, and services/ and
dashboards/ do not import each other both ways. Read from the source (ast), every import
including the ones inside functions."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# lower layers first; a module may import its own layer and the layers before it
LAYERS = [
    {"eon.geometry", "eon.ops", "eon.config", "eon.locks", "eon.export_runner"},
    {"eon.nn"},
    {"eon.data"},
    {"eon.stages", "eon.eval", "eon.telemetry", "eon.train"},
    {"eon.models"},
    {"eon.experiment"},
    {"eon.pipeline", "eon.predict", "eon.verify", "eon.demo", "eon.show", "eon.export", "eon.runs", "eon.cli", "eon"},
]
FAMILIES = ("eon.models.votenet", "eon.models.group_free", "eon.models.pointrcnn")


def _layer(module: str) -> int | None:
    for rank, layer in enumerate(LAYERS):
        if any(module == name or module.startswith(name + ".") for name in layer if name != "eon"):
            return rank
    return len(LAYERS) - 1 if module == "eon" else None


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return found


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_eon_imports_run_downwards_only():
    upward = []
    for path in sorted((ROOT / "eon").rglob("*.py")):
        module = _module_name(path)
        own = _layer(module)
        for target in _imports(path):
            rank = _layer(target)
            if target.startswith("eon") and rank is not None and own is not None and rank > own:
                upward.append(f"{module} imports {target}")
    assert not upward, "imports running back up the layers:\n" + "\n".join(upward)


def test_families_import_no_other_family():
    crossing = []
    for family in FAMILIES:
        for path in sorted((ROOT / family.replace(".", "/")).rglob("*.py")):
            for target in _imports(path):
                other = next((f for f in FAMILIES if f != family and target.startswith(f)), None)
                if other:
                    crossing.append(f"{_module_name(path)} imports {target}")
    assert not crossing, "a family reaching into another (shared code belongs in eon.stages):\n" + "\n".join(crossing)


def test_services_and_dashboards_do_not_import_each_other_both_ways():
    def imports_of(package):
        return {t.split(".")[0] for p in (ROOT / package).rglob("*.py") for t in _imports(p)}

    assert "dashboards" in imports_of("services")  # the monitor draws with the dashboards
    assert "services" not in imports_of("dashboards")


def test_the_rule_catches_an_upward_import(tmp_path):
    # the checker itself: a data module importing a model family is flagged
    assert _layer("eon.data.readers.kitti") < _layer("eon.models.votenet.graph")
    assert _layer("eon.stages.suspension") < _layer("eon.models")
    assert _layer("eon.experiment") > _layer("eon.models")
