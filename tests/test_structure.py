"""The shape of the code: no import circle among the project's modules, and fingerprints that run folders made
before the restructuring (issue 12) still match, so such folders rerun with every stage up to date."""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path

from helpers import make_model, make_scene, write_job

import riskflow
from workflow.checks import check_job
from workflow.job import load_job
from workflow.pipeline import planned_stages, stage_fingerprints
from workflow.progress import Progress
from workflow.run import NullRecorder, Run
from workflow.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("riskflow", "workflow")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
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
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {module_name(p) for p in files}
    return {module_name(p): project_imports(p, modules) for p in files}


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


def test_a_stage_module_imports_neither_the_driver_nor_another_stage():
    graph = import_graph()
    stages = {m for m in graph if m.startswith("workflow.stages.")}
    for m in stages:
        assert not graph[m] & (stages | {"workflow.pipeline", "workflow.cli"}), m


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
