"""The layering, checked over the import graph (every import statement, at module top or inside a
function) and by importing: the core never reaches the orchestration or the command line,
schemas reach into the core only for its foundation, tasks never import flows, and the wheel
installs nothing under a top-level name another distribution could hold."""
from __future__ import annotations

import ast
import subprocess
import sys
import os
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: Installed package name -> folder in the repository (pyproject.toml's package-dir).
PACKAGES = {"tunnelclean": "tunnelclean", "tunnelclean_cli": "cli", "tunnelclean_data": "data",
            "tunnelclean_flows": "flows", "tunnelclean_tasks": "tasks",
            "tunnelclean_schemas": "schemas"}

#: What the core must never import: the orchestrator, the command line and the layers above it.
NOT_IN_CORE = ("prefect", "prefect_dask", "typer", "tunnelclean_flows", "tunnelclean_tasks",
               "tunnelclean_cli")

#: The core modules the parameter models may use: the exception tree, the shared defaults,
#: the file-system checks their validators run (a folder given as a cloud, an unwritable
#: output, a full disk) and the class names the LAS writer puts in its lookup VLR. Nothing else
#: of the core: the arrow runs from the core to schemas.
SCHEMA_FOUNDATION = {"tunnelclean", "tunnelclean.errors", "tunnelclean.defaults",
                     "tunnelclean.io", "tunnelclean.io.common", "tunnelclean.io.publish",
                     "tunnelclean.io.las", "tunnelclean.geometry", "tunnelclean.geometry.up"}

#: Numerical libraries: a flow that imports one holds logic beyond wiring.
ARRAY_LIBS = ("numpy", "scipy", "pandas", "pyarrow", "torch", "open3d", "laspy", "sklearn")


def _modules() -> dict[str, Path]:
    """Every module of the installed packages, by its installed dotted name."""
    out = {}
    for pkg, folder in PACKAGES.items():
        for f in sorted((REPO / folder).rglob("*.py")):
            rel = f.relative_to(REPO / folder).with_suffix("")
            parts = [pkg, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def _imports(path: Path, name: str) -> set[str]:
    """Dotted names ``path`` imports (relative imports resolved against module ``name``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[:len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)   # from pkg import module
    return found


MODULES = _modules()
IMPORTS = {m: _imports(p, m) for m, p in MODULES.items()}


def _within(name: str, roots) -> bool:
    return any(name == r or name.startswith(r + ".") for r in roots)


def _edges(mod: str) -> set[str]:
    """Project modules that importing ``mod`` runs: what it imports, and the packages above."""
    out = set()
    for imp in IMPORTS[mod]:
        parts = imp.split(".")
        for i in range(1, len(parts) + 1):
            if ".".join(parts[:i]) in MODULES:
                out.add(".".join(parts[:i]))
    return out - {mod}


def test_the_module_list_covers_the_packages():
    assert {"tunnelclean.denoise.methods", "tunnelclean_cli.commands",
            "tunnelclean_flows.denoise", "tunnelclean_tasks.cached_stages",
            "tunnelclean_schemas.denoise"} <= set(MODULES)


def test_the_core_never_imports_the_orchestration_or_the_cli():
    bad = {m: sorted(i for i in IMPORTS[m] if _within(i, NOT_IN_CORE))
           for m in MODULES if _within(m, ["tunnelclean"])}
    assert not {m: i for m, i in bad.items() if i}


def test_the_core_imports_without_prefect_or_the_cli():
    """Every core module imports with Prefect, Typer, the flows, the tasks and the CLI made
    unimportable: the core is usable and testable without the orchestrator."""
    core = sorted(m for m in MODULES if _within(m, ["tunnelclean"]))
    code = f"""
import importlib.abc, sys
BLOCKED = {NOT_IN_CORE!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked: the core must not need it")
sys.meta_path.insert(0, Block())
import importlib
for m in {core!r}:
    importlib.import_module(m)
print("imported", len({core!r}))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert r.returncode == 0, r.stderr[-3000:]


def test_schemas_reach_into_the_core_only_for_its_foundation():
    bad = {}
    for m in MODULES:
        if _within(m, ["tunnelclean_schemas"]):
            core = {e for e in _edges(m) if _within(e, ["tunnelclean"])}
            if core - SCHEMA_FOUNDATION:
                bad[m] = sorted(core - SCHEMA_FOUNDATION)
    assert not bad


def test_no_import_cycle_runs_through_schemas():
    """The arrow is one-way: nothing a schema module imports (directly or through the core)
    leads back to that module."""
    for start in (m for m in MODULES if _within(m, ["tunnelclean_schemas"])):
        seen, todo = set(), list(_edges(start))
        while todo:
            m = todo.pop()
            assert m != start, f"{start} imports itself through the core"
            if m not in seen:
                seen.add(m)
                todo.extend(_edges(m))


def test_the_foundation_of_schemas_imports_no_schema():
    """Schemas build on tunnelclean.io (and the rest of their foundation), never the reverse:
    nothing the foundation imports, directly or through other modules, at module top or inside
    a function, is a schema module. Importing any io module runs the whole io package, so every
    io module counts as foundation."""
    start = SCHEMA_FOUNDATION | {m for m in MODULES if _within(m, ["tunnelclean.io"])}
    via, todo = {m: None for m in start}, sorted(start)
    while todo:
        m = todo.pop()
        for e in sorted(_edges(m)):
            if e not in via:
                via[e] = m
                todo.append(e)

    def chain(m):
        return chain(via[m]) + [m] if via[m] else [m]

    bad = [" -> ".join(chain(m)) for m in sorted(via) if _within(m, ["tunnelclean_schemas"])]
    assert not bad


def test_schemas_import_no_flows_tasks_or_cli():
    bad = {m: sorted(i for i in IMPORTS[m] if _within(i, NOT_IN_CORE))
           for m in MODULES if _within(m, ["tunnelclean_schemas"])}
    assert not {m: i for m, i in bad.items() if i}


def test_tasks_never_import_flows_or_the_cli():
    bad = {m: sorted(i for i in IMPORTS[m] if _within(i, ["tunnelclean_flows", "tunnelclean_cli"]))
           for m in MODULES if _within(m, ["tunnelclean_tasks"])}
    assert not {m: i for m, i in bad.items() if i}


def test_flows_never_import_the_cli_nor_array_libraries():
    bad = {}
    for m in MODULES:
        if _within(m, ["tunnelclean_flows"]):
            libs = {i.split(".")[0] for i in IMPORTS[m] if _within(i, ARRAY_LIBS)}
            cli = {i for i in IMPORTS[m] if _within(i, ["tunnelclean_cli"])}
            wrong = libs | cli
            if wrong:
                bad[m] = sorted(wrong)
    assert not bad


def test_nothing_imports_a_folder_by_its_bare_name():
    """flows/, tasks/ and schemas/ install as tunnelclean_*: importing ``schemas`` (possible
    from the repository root) would load a second copy of every class."""
    files = [p for d in ("tunnelclean", "cli", "flows", "tasks", "schemas", "tests", "benchmarks",
                         "docs") for p in (REPO / d).rglob("*.py")]
    bad = {}
    for f in files:
        names = _imports(f, f.stem)
        wrong = sorted(i for i in names if _within(i, ["flows", "tasks", "schemas", "cli",
                                                       "tunnelclean.cli"]))
        if wrong:
            bad[str(f.relative_to(REPO))] = wrong
    assert not bad


def test_pyproject_lists_every_package_under_its_installed_name():
    tomllib = pytest.importorskip("tomllib")
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {m for m, p in MODULES.items() if p.name == "__init__.py"}
    assert set(conf["packages"]) == found
    assert conf["package-dir"] == {k: v for k, v in PACKAGES.items() if k != "tunnelclean"}
    assert conf.get("package-dir", {}).get("tunnelclean") is None


def test_the_wheel_installs_no_collision_prone_top_level_names(tmp_path):
    """Build the wheel from a copy of the sources; its top-level names are the five packages."""
    # the environment's own setuptools builds it (no download); 70.1 builds wheels without `wheel`
    pytest.importorskip("setuptools", minversion="70.1")
    src = tmp_path / "src"
    src.mkdir()
    for d in PACKAGES.values():
        subprocess.run(["cp", "-r", str(REPO / d), str(src / d)], check=True)
    for f in ("pyproject.toml", "README.md"):
        (src / f).write_bytes((REPO / f).read_bytes())
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(tmp_path / "dist"), str(src)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("tunnelclean-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == set(PACKAGES)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "tunnelclean = tunnelclean_cli:app" in zipfile.ZipFile(wheel).read(entry).decode()
    # a non-editable install carries the presets and the models: they load from the install
    assert "tunnelclean_data/configs/any.yaml" in names
    assert {"tunnelclean_data/models/tunnel/model.pt",
            "tunnelclean_data/models/tunnel/record.json"} <= set(names)
    assert not [n for n in names if n.endswith("last.pt")]
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                        str(target), str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    probe = ("import tunnelclean.model.store as s; from tunnelclean_schemas.synth import "
             "load_preset; load_preset('any-rough'); print(s.resolve_model_dir('tunnel'))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(target)})
    assert r.returncode == 0, r.stderr[-3000:]
    assert Path(r.stdout.strip()).is_relative_to(target)


#: Each shared piece in the room of its kind (issue 24): ``module`` is imported from ``home``,
#: never from ``not_from`` (the room it left), by anyone.
HOMES = [
    ("fit_centreline", "tunnelclean.geometry.axis", "tunnelclean.denoise.arrays"),
    ("axis_sample_step", "tunnelclean.geometry.axis", "tunnelclean.denoise.arrays"),
    ("sample_range", "tunnelclean.geometry.axis", "tunnelclean.denoise.arrays"),
    ("up_axis_vector", "tunnelclean.geometry.up", "tunnelclean_schemas.common"),
    ("write_table", "tunnelclean.io.tables", "tunnelclean.section_tables"),
]


@pytest.mark.parametrize("name,home,not_from", HOMES)
def test_shared_code_is_imported_from_its_home(name, home, not_from):
    assert name in getattr(__import__(home, fromlist=[name]), "__all__")
    users = [m for m, imps in IMPORTS.items() if f"{not_from}.{name}" in imps]
    assert not users, f"{name} imported from {not_from} (its home is {home}) by {users}"


def test_sectioning_and_geometry_never_import_the_denoise_pipeline():
    """Geometry and the section tables measure a cloud: the pipeline that cleans it is above
    them (the axis fit they share lives in geometry)."""
    low = [m for m in MODULES if _within(m, ["tunnelclean.geometry", "tunnelclean.section_tables"])]
    bad = {m: sorted(i for i in IMPORTS[m] if _within(i, ["tunnelclean.denoise"])) for m in low}
    assert not {m: v for m, v in bad.items() if v}


def test_the_console_is_the_command_lines():
    """What the terminal shows (progress bars, the summary) lives in the CLI: no core module
    imports rich or a console module."""
    core = [m for m in MODULES if _within(m, ["tunnelclean"])]
    assert "tunnelclean.console" not in MODULES and "tunnelclean_cli.console" in MODULES
    bad = {m: sorted(i for i in IMPORTS[m] if _within(i, ["rich", "tunnelclean_cli"]))
           for m in core}
    assert not {m: v for m, v in bad.items() if v}

