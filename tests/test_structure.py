"""The shape of the code: subpackages that depend one way, each imported through its public face, no import
circle, no private import across modules, no file over 500 lines; and fingerprints that run folders made before
the restructurings (issues 12 and 25) still match, so such folders rerun with every stage up to date.

Each rule is a function over the parsed code, and each is also shown to fail on a planted violation."""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path

from helpers import REPO, make_model, make_scene, write_job

import riskflow
from workflow.checks import check_job
from workflow.job import load_job
from workflow.pipeline import planned_stages, stage_fingerprints
from workflow.progress import Progress
from workflow.run import NullRecorder, Run
from workflow.rundir import RunDir

PACKAGES = ("riskflow", "workflow")
MAX_LINES = 500
# What each part of riskflow/ may import: the root leaves (classes, seeding, jsonable) import nothing of ours.
LAYERS = {
    "root": set(),
    "raster": {"root"},
    "synth": {"root", "raster"},
    "perception": {"root", "raster"},
    "planning": {"root", "raster"},
    "assignment": {"root", "raster", "planning"},
    "reporting": {"root", "raster", "perception", "planning", "assignment"},
    "recording": {"root", "raster", "perception", "planning", "assignment"},
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules a file imports anywhere in it (function-level imports too)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            for a in node.names:
                if f"{base}.{a.name}" in modules:
                    out.add(f"{base}.{a.name}")
                elif base in modules:
                    out.add(base)
    return out - {name}


def import_graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")]
    modules = {module_name(p) for p in files}
    return {module_name(p): project_imports(p, modules) for p in files}


def part(module: str) -> str:
    """The part of the project a module belongs to: a subpackage of riskflow, "root" (its leaves), or "workflow"."""
    names = module.split(".")
    if names[0] != "riskflow":
        return names[0]
    return names[1] if len(names) > 1 and names[1] in LAYERS else "root"


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports that run against the layering: riskflow importing workflow, or a subpackage one it may not."""
    out = []
    for m, deps in sorted(graph.items()):
        if not m.startswith("riskflow"):
            continue
        for d in sorted(deps):
            if part(d) != part(m) and part(d) not in LAYERS[part(m)]:
                out.append(f"{m} imports {d}")
    return out


def code_files() -> list[Path]:
    return sorted(p for d in (*PACKAGES, "tests", "benchmarks") for p in (REPO / d).rglob("*.py"))


def import_froms(path: str, source: str):
    """(module, imported name, line) of every `from … import …` in the source of `path`, relative ones resolved."""
    package = list(Path(path).with_suffix("").parts[:-1])
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            for a in node.names:
                yield module, a.name, node.lineno


def face_violations(path: str, source: str) -> list[str]:
    """Imports of a riskflow subpackage's modules from outside it: outside code uses the subpackage's `__all__`."""
    rel = Path(path).parts
    own = rel[1] if rel[0] == "riskflow" and len(rel) > 2 else None
    out = []
    for module, name, line in import_froms(path, source):
        names = module.split(".")
        if names[0] == "riskflow" and len(names) > 2 and names[1] in LAYERS and names[1] != own:
            out.append(f"{path}:{line} from {module} import {name} (use riskflow.{names[1]})")
    return out


def private_imports(path: str, source: str) -> list[str]:
    """Names with a leading underscore imported from another module of ours (tests' helpers included)."""
    ours = (*PACKAGES, "helpers", "conftest") + tuple(p.stem for p in (REPO / "tests").rglob("test_*.py"))
    return [f"{path}:{line} from {module} import {name}" for module, name, line in import_froms(path, source)
            if name.startswith("_") and module.split(".")[0] in ours and not name.startswith("__")]


def long_files(files: list[Path], limit: int = MAX_LINES) -> list[str]:
    return [f"{p}: {n} lines" for p in files if (n := len(p.read_text(encoding="utf-8").splitlines())) > limit]


def find_circle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of imports, if there is one (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_no_import_circle_among_the_projects_modules():
    graph = import_graph()
    assert "workflow.pipeline" in graph["workflow.cli"] and "workflow.run" in graph["workflow.stages.plan"]  # the scan sees imports
    assert find_circle(graph) is None, " → ".join(find_circle(graph))


def test_the_circle_finder_finds_a_circle():
    assert find_circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_subpackages_depend_one_way():
    graph = import_graph()
    assert "raster" in {part(d) for d in graph["riskflow.perception.checkpoint"]}  # the scan sees the faces' imports
    assert layer_violations(graph) == []


def test_the_layering_check_finds_a_planted_back_arrow():
    graph = {"riskflow.raster.geo": {"riskflow.planning.cost"}, "riskflow.planning.cost": {"riskflow.raster.geo"},
             "riskflow.reporting.figures": {"workflow.run"}, "riskflow.planning.paths": {"riskflow.classes"}}
    assert layer_violations(graph) == ["riskflow.raster.geo imports riskflow.planning.cost",
                                       "riskflow.reporting.figures imports workflow.run"]


def test_every_subpackage_has_a_face():
    for init in sorted((REPO / "riskflow").glob("*/__init__.py")):
        name = module_name(init)
        mod = __import__(name, fromlist=["__all__"])
        assert (mod.__doc__ or "").strip(), f"{name} has no docstring"
        assert mod.__all__ and all(hasattr(mod, n) for n in mod.__all__), f"{name}: __all__ missing or broken"
        modules = {p.stem for p in init.parent.glob("*.py")} - {"__init__"}
        for m in modules:  # the docstring maps every module
            assert m in mod.__doc__, f"{name}'s docstring does not say what {m} holds"
    assert len([p for p in (REPO / "riskflow").glob("*.py")]) <= 6


def test_outside_code_imports_only_a_subpackages_public_names():
    found = [v for p in code_files() for v in face_violations(str(p.relative_to(REPO)), p.read_text(encoding="utf-8"))]
    assert found == []


def test_the_face_check_finds_a_planted_deep_import():
    src = "from riskflow.planning.cost import risk_cost\nfrom riskflow.planning import risk_cost\n"
    assert face_violations("workflow/stages/cost.py", src) == [
        "workflow/stages/cost.py:1 from riskflow.planning.cost import risk_cost (use riskflow.planning)"]
    assert face_violations("riskflow/planning/blocking.py", src) == []  # inside its own subpackage


def test_no_private_import_across_modules():
    found = [v for p in code_files() for v in private_imports(str(p.relative_to(REPO)), p.read_text(encoding="utf-8"))]
    assert found == []


def test_the_private_import_check_finds_a_planted_one():
    src = "from .job_sections import _address\nfrom helpers import _scene\nfrom numpy import _core\n"
    assert private_imports("workflow/job.py", src) == ["workflow/job.py:1 from workflow.job_sections import _address",
                                                       "workflow/job.py:2 from helpers import _scene"]


def test_no_file_over_500_lines():
    assert long_files(code_files()) == []


def test_the_length_check_finds_a_planted_long_file(tmp_path):
    (tmp_path / "long.py").write_text("x = 1\n" * (MAX_LINES + 1))
    (tmp_path / "short.py").write_text("x = 1\n" * MAX_LINES)
    assert long_files(sorted(tmp_path.glob("*.py"))) == [f"{tmp_path / 'long.py'}: {MAX_LINES + 1} lines"]


def test_a_stage_module_imports_neither_the_driver_nor_another_stage():
    graph = import_graph()
    stages = {m for m in graph if m.startswith("workflow.stages.")}
    for m in stages:
        assert not graph[m] & (stages | {"workflow.pipeline", "workflow.cli"}), m


def stage_importers(graph: dict[str, set[str]]) -> list[str]:
    """Modules of workflow/ outside stages/ that import a stage module, other than the drivers (pipeline, cli)."""
    return [f"{m} imports {d}" for m, deps in sorted(graph.items()) for d in sorted(deps)
            if m.startswith("workflow.") and not m.startswith("workflow.stages") and m not in ("workflow.pipeline", "workflow.cli")
            and d.startswith("workflow.stages.")]


def test_only_the_drivers_import_a_stage():
    assert stage_importers(import_graph()) == []
    assert stage_importers({"workflow.resample": {"workflow.stages.infer", "workflow.infer"}}) == [
        "workflow.resample imports workflow.stages.infer"]


def test_fingerprints_change_only_when_a_stage_changes_on_purpose(tmp_path):
    """tests/data/fingerprints.json holds every stage's fingerprint for this job, input-file hashes pinned.

    Equal fingerprints are what let an existing run folder rerun as "up to date, skipped" (first pinned by the code
    of cd2bceb, before the stages were restructured). A setting that changes a stage's results must change its
    fingerprint, and then old folders rerun that stage by design: regenerate the file deliberately with
    RISKFLOW_UPDATE_FINGERPRINTS=1 and say so in the commit. Anything else that changes them is a bug.
    """
    fixture = Path(__file__).parent / "data/fingerprints.json"
    assert riskflow.__version__ == "0.1.0", "fingerprints hash the version: a new version reruns old folders by design"
    make_scene(tmp_path / "scene", size=64)
    make_model(tmp_path / "model.pt")
    path = write_job(tmp_path, points={"vehicles": {"v1": [2, 2]}, "demands": {"d1": [60, 60]}})
    job = load_job(path)
    rd = RunDir(tmp_path / "out")
    run = Run(job, path, rd, None, Progress(rd.file("run.log"), quiet=True), NullRecorder(), check_job(job, path, "run"))
    for p in (run.mosaic, run.labels, job.model.checkpoint):
        run.hashes[str(p)] = "pinned-" + Path(p).name
    stage_fingerprints(run, planned_stages(job, "run"))
    if os.environ.get("RISKFLOW_UPDATE_FINGERPRINTS") == "1":
        fixture.write_text(json.dumps(run.fps, indent=1) + "\n")
    assert run.fps == json.loads(fixture.read_text())
