"""The package layout (docs/ARCHITECTURE.md), read from the import graph with ``ast``.

Every import counts, the ones inside functions too: an import placed in a function to dodge a
cycle is still a cycle. Each failure prints what to fix (the modules, the edges, the lines)."""

from __future__ import annotations

import ast
import importlib
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "python" / "fastervoxelpose"
DOCS = ROOT / "docs"

#: The folders of the package, bottom to top: a module may import its own folder and the folders
#: before it, never one after it (data flows one way). ``_moved`` (the old import paths) sits
#: on top; the package's ``__init__`` re-exports the public names from below.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("_core",),
    ("core",),
    ("rigs",),
    ("volume",),
    ("models",),
    ("io",),
    ("refine",),
    ("tracking", "exports"),
    ("runtime",),
    ("video",),
    ("datasets",),
    ("evaluation",),
    ("training",),
    ("bench", "cli"),
    ("__main__", "_moved", "__init__"),
)
#: Where argparse and ``def main`` may appear.
PROGRAM_FOLDERS = ("cli", "bench")
#: The one module that imports the compiled Rust core.
CORE_WRAPPER = "fastervoxelpose.core.kernels"


@dataclass
class Module:
    name: str
    path: Path
    is_package: bool
    tree: ast.Module
    #: (line, imported module, names imported from it) for every fastervoxelpose import
    imports: list[tuple[int, str, tuple[str, ...]]] = field(default_factory=list)

    @property
    def folder(self) -> str:
        parts = self.name.split(".")
        return parts[1] if len(parts) > 1 else "__init__"


def _absolute(module: Module, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.name.split(".") if module.is_package else module.name.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@lru_cache(maxsize=1)
def modules() -> dict[str, Module]:
    found: dict[str, Module] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        found[".".join(parts)] = Module(".".join(parts), path, is_package, ast.parse(path.read_text(), str(path)))
    for module in found.values():
        for node in ast.walk(module.tree):
            if isinstance(node, ast.Import):
                module.imports += [(node.lineno, a.name, ()) for a in node.names if a.name.startswith("fastervoxelpose")]
            elif isinstance(node, ast.ImportFrom):
                target = _absolute(module, node)
                if target.startswith("fastervoxelpose"):
                    module.imports.append((node.lineno, target, tuple(a.name for a in node.names)))
    return found


def edges() -> dict[str, dict[str, int]]:
    """module -> {module it imports: line}. ``from pkg import sub`` counts as importing ``pkg.sub``;
    importing ``a.b.c`` imports ``a`` and ``a.b`` too, except a module's own ancestors."""
    mods = modules()
    graph: dict[str, dict[str, int]] = {name: {} for name in mods}
    for module in mods.values():
        for line, target, names in module.imports:
            targets = [target] + [f"{target}.{n}" for n in names if f"{target}.{n}" in mods]
            for t in targets:
                parts = t.split(".")
                for i in range(1, len(parts) + 1):
                    u = ".".join(parts[:i])
                    if u in mods and u != module.name and not module.name.startswith(u + "."):
                        graph[module.name].setdefault(u, line)
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_cycles_are_found() -> None:
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 1}, "b": {}}) == []


def test_no_import_cycles_counting_function_local_imports() -> None:
    graph = edges()
    found = cycles(graph)
    report = []
    for component in found:
        inside = set(component)
        report += [f"  {a} -> {b} (line {line})" for a in component for b, line in graph[a].items() if b in inside]
    assert not found, "import cycles (the edges inside each):\n" + "\n".join(report)


def _layer(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for i, folders in enumerate(LAYERS):
        if top in folders:
            return i
    raise AssertionError(f"{module}: the folder {top!r} is in no layer of LAYERS (tests/test_layout.py)")


def test_data_flows_one_way_through_the_layers() -> None:
    wrong = []
    for module, targets in edges().items():
        for target, line in targets.items():
            if _layer(target) > _layer(module):
                wrong.append(f"  {module} (line {line}) imports {target}, a layer above it")
    assert not wrong, "imports against the layer order (LAYERS):\n" + "\n".join(sorted(wrong))


def test_every_module_lives_in_a_folder() -> None:
    top = [m for m in modules() if m.count(".") == 1 and not modules()[m].is_package]
    assert sorted(top) == ["fastervoxelpose.__main__", "fastervoxelpose._moved"], top


def _uses(module: Module, name: str) -> list[int]:
    return [line for line, target, names in _all_imports(module) if target == name or target.startswith(name + ".")]


def _all_imports(module: Module) -> list[tuple[int, str, tuple[str, ...]]]:
    out = []
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, ()) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append((node.lineno, _absolute(module, node) if node.level else node.module or "",
                        tuple(a.name for a in node.names)))
    return out


def test_argparse_and_main_only_in_the_programs() -> None:
    wrong = []
    for module in modules().values():
        if module.folder in PROGRAM_FOLDERS or module.name == "fastervoxelpose.__main__":
            continue
        wrong += [f"  {module.name} imports argparse (line {line})" for line in _uses(module, "argparse")]
        wrong += [f"  {module.name} defines main (line {node.lineno})" for node in module.tree.body
                  if isinstance(node, ast.FunctionDef) and node.name == "main"]
        wrong += [f"  {module.name} runs as a script (line {node.lineno})" for node in module.tree.body
                  if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test)]
    assert not wrong, "programs outside cli/ and bench/:\n" + "\n".join(wrong)


def test_only_the_kernel_wrapper_imports_the_rust_core() -> None:
    wrong = []
    for module in modules().values():
        lines = [line for line, target, names in module.imports
                 if target == "fastervoxelpose._core" or (target == "fastervoxelpose" and "_core" in names)]
        if lines and module.name != CORE_WRAPPER:
            wrong.append(f"  {module.name} (lines {lines})")
    assert not wrong, f"modules importing fastervoxelpose._core besides {CORE_WRAPPER}:\n" + "\n".join(wrong)


def _definitions(pattern: str) -> list[str]:
    """Every function or method whose name matches ``pattern``, as ``module:Class.name``."""
    out = []
    for module in modules().values():
        for node in ast.walk(module.tree):
            if isinstance(node, ast.ClassDef):
                out += [f"{module.name}:{node.name}.{f.name}" for f in node.body
                        if isinstance(f, ast.FunctionDef) and re.fullmatch(pattern, f.name)]
        out += [f"{module.name}:{f.name}" for f in module.tree.body
                if isinstance(f, ast.FunctionDef) and re.fullmatch(pattern, f.name)]
    return sorted(out)


def test_one_function_for_each_job() -> None:
    assert _definitions(r"load_rig|resolve_rig|load_rig_file") == ["fastervoxelpose.rigs.formats:load_rig"]
    assert _definitions(r"letterbox") == ["fastervoxelpose.core.geometry:HeatmapGeometry.letterbox"]
    assert _definitions(r"adapted|adapt_to") == ["fastervoxelpose.core.config:ModelConfig.adapted"]
    assert _definitions(r"root_of|skeleton_root|pose_root|root_positions") == \
        ["fastervoxelpose.core.skeletons:pose_root"]


def test_nothing_outside_the_model_reaches_into_its_builders() -> None:
    wrong = [f"  {m.name} (line {node.lineno})" for m in modules().values() for node in ast.walk(m.tree)
             if isinstance(node, ast.Attribute) and node.attr == "_builders"
             and m.name != "fastervoxelpose.models.faster_voxelpose"]
    assert not wrong, "model._builders used outside models/faster_voxelpose.py:\n" + "\n".join(wrong)


def test_every_package_import_names_a_module_and_a_name_that_exist() -> None:
    """Function-local imports run late; a wrong one fails only when its function runs."""
    mods = modules()
    wrong = []
    for module in mods.values():
        for line, target, names in module.imports:
            names = tuple(n for n in names if not (target == "fastervoxelpose" and n == "_core"))
            if target not in mods and target != "fastervoxelpose._core":
                wrong.append(f"  {module.name} line {line}: no module {target}")
                continue
            if target == "fastervoxelpose._core":
                continue
            defined = _top_level_names(mods[target])
            for name in names:
                if name != "*" and name not in defined and f"{target}.{name}" not in mods:
                    wrong.append(f"  {module.name} line {line}: {target} has no {name}")
    assert not wrong, "imports of what does not exist:\n" + "\n".join(wrong)


def _top_level_names(module: Module) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(module.tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)) and node in module.tree.body:
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)) and node in module.tree.body:
            names |= {a.asname or a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.If) and node in module.tree.body:  # TYPE_CHECKING blocks
            for inner in node.body:
                if isinstance(inner, (ast.Import, ast.ImportFrom)):
                    names |= {a.asname or a.name.split(".")[0] for a in inner.names}
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and node in module.tree.body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {t.id for t in targets if isinstance(t, ast.Name)}
    if module.name == "fastervoxelpose":
        names |= set(_lazy_names())
    return names


def _lazy_names() -> dict[str, str]:
    import fastervoxelpose
    return dict(fastervoxelpose._LAZY)


def test_the_old_import_paths_are_the_modules_at_the_new_ones() -> None:
    from fastervoxelpose._moved import MOVED

    assert MOVED, "no old paths"
    for old, new in MOVED.items():
        assert new in modules(), f"MOVED[{old!r}] = {new!r}: no such module"
        assert old not in modules(), f"{old} is a module of its own and an old path"
        old_module, new_module = importlib.import_module(old), importlib.import_module(new)
        assert old_module is new_module, old
        assert new_module.__spec__ is not None and new_module.__spec__.name == new, new_module.__spec__


def test_an_old_program_path_names_its_command() -> None:
    import subprocess
    import sys

    env = {"PYTHONPATH": str(PACKAGE.parent), "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-m", "fastervoxelpose.zoo", "run", "shelf"], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 1 and "run 'fastervoxelpose ship RUN_DIR NAME'" in done.stderr, done.stderr


def test_the_documented_import_paths_still_import() -> None:
    """Every ``from fastervoxelpose.X import a, b`` in docs/, README.md and examples/ works."""
    texts = [p.read_text() for p in [*DOCS.glob("*.md"), ROOT / "README.md", *(ROOT / "examples").glob("*.py")]]
    statements = set()
    for text in texts:
        for match in re.finditer(r"from (fastervoxelpose[\w.]*) import \(?([\w ,\n]+?)\)?(?:\n(?! )|$| #)", text):
            names = [n.strip().split(" as ")[0] for n in match.group(2).replace("\n", " ").split(",") if n.strip()]
            statements.add((match.group(1), tuple(names)))
    assert len(statements) > 10, statements
    wrong = []
    for module, names in sorted(statements):
        try:
            imported = importlib.import_module(module)
        except ImportError as exc:
            wrong.append(f"  {module}: {exc}")
            continue
        wrong += [f"  {module} has no {n}" for n in names if not hasattr(imported, n)
                  and importlib.util.find_spec(f"{module}.{n}") is None]
    assert not wrong, "documented imports that fail:\n" + "\n".join(wrong)


#: ``docs/METHOD.md §4.3``, and the sections listed after it: ``§4.3-§4.5``, ``§8, §12.2``
CITATION = re.compile(r"docs/([\w-]+\.md) (§\d+(?:\.\d+)*(?:(?:, |-)§\d+(?:\.\d+)*)*)")


def test_every_cited_method_section_exists() -> None:
    """Docstrings cite the method notes as ``docs/METHOD.md §4.2``: each file and section exists."""
    headings: dict[str, set[str]] = {}
    for doc in DOCS.glob("*.md"):
        headings[doc.name] = set(re.findall(r"^#+ (\d+(?:\.\d+)*)\b", doc.read_text(), re.M))
    cited, wrong = 0, []
    for module in modules().values():
        for match in CITATION.finditer(module.path.read_text()):
            doc, sections = match.groups()
            for section in re.findall(r"§(\d+(?:\.\d+)*)", sections):
                cited += 1
                if section not in headings.get(doc, set()):
                    wrong.append(f"  {module.name}: docs/{doc} §{section}")
    stale = [m.name for m in modules().values() if "reference-method.md" in m.path.read_text()]
    assert cited >= 10, cited
    assert not wrong, "citations of sections that do not exist:\n" + "\n".join(wrong)
    assert not stale, f"citations of a file outside the repository: {stale}"


@pytest.mark.parametrize("name", sorted(n for n in modules() if not n.endswith("__main__")))
def test_every_module_imports(name: str) -> None:
    importlib.import_module(name)


def _callers_of(name: str) -> list[str]:
    out = []
    for module in modules().values():
        for node in ast.walk(module.tree):
            if isinstance(node, ast.ClassDef):
                funcs = [(f"{node.name}.{f.name}", f) for f in node.body if isinstance(f, ast.FunctionDef)]
            elif isinstance(node, ast.Module):
                funcs = [(f.name, f) for f in node.body if isinstance(f, ast.FunctionDef)]
            else:
                continue
            for label, func in funcs:
                if any(isinstance(c, ast.Call) and getattr(c.func, "id", getattr(c.func, "attr", None)) == name
                       for c in ast.walk(func)):
                    out.append(f"{module.name}:{label}")
    return sorted(out)


def test_one_frame_loop() -> None:
    """Pipeline is the one loop: run_inference is a use of it, and only it turns outputs into people."""
    assert _callers_of("frame_people") == ["fastervoxelpose.runtime.pipeline:Pipeline._finish"]
    assert "fastervoxelpose.runtime.pipeline:run_inference" in _callers_of("Pipeline")


def test_one_stats_type() -> None:
    """What infer prints and what Pipeline.stats holds is one InferenceStats (PipelineStats: its older name)."""
    from fastervoxelpose.runtime import pipeline

    classes = [f"{m.name}:{n.name}" for m in modules().values() for n in ast.walk(m.tree)
               if isinstance(n, ast.ClassDef) and n.name.endswith("Stats")]
    assert classes == ["fastervoxelpose.runtime.pipeline:InferenceStats"], classes
    assert pipeline.PipelineStats is pipeline.InferenceStats


def test_model_config_holds_no_training_only_field() -> None:
    """The losses' settings are a LossConfig of the training side (models/losses.py)."""
    from fastervoxelpose.core.config import TRAINING_ONLY_KEYS, ModelConfig
    from fastervoxelpose.models.losses import LossConfig

    assert not set(TRAINING_ONLY_KEYS) & set(ModelConfig.__dataclass_fields__)
    assert set(TRAINING_ONLY_KEYS) == set(LossConfig.__dataclass_fields__)


def test_only_the_model_builds_volume_builders() -> None:
    """The pictures draw the planes the model computed (``keep_planes=True``), not a rebuilt copy."""
    assert [c for c in _callers_of("VolumeBuilder") if not c.startswith("fastervoxelpose.bench.")] == [
        "fastervoxelpose.models.faster_voxelpose:FasterVoxelPose._builder"]


def test_the_model_ops_are_written_once_for_numpy_and_torch() -> None:
    """top_k_peaks, height_from_heatmap, soft_argmax_2d and fuse_planes live in core/array_ops.py
    (torch-free); the model's versions only hand it torch's primitives, the ONNX path has none."""
    pattern = r"top_k_peaks|refine_peak_1d|height_from_heatmap|soft_argmax_2d|fuse_planes"
    found = _definitions(pattern)
    assert [d for d in found if d.startswith("fastervoxelpose.core.")] == [
        f"fastervoxelpose.core.array_ops:{n}" for n in
        ("fuse_planes", "height_from_heatmap", "refine_peak_1d", "soft_argmax_2d", "top_k_peaks")]
    others = [d for d in found if not d.startswith("fastervoxelpose.core.")]
    assert all(d.startswith("fastervoxelpose.models.") for d in others), others
    for d in others:
        module, name = d.split(":")
        func = next(f for f in modules()[module].tree.body if isinstance(f, ast.FunctionDef) and f.name == name)
        body = [n for n in func.body if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
        assert len(body) == 1 and isinstance(body[0], ast.Return) and f"array_ops.{name}(" in ast.unparse(body[0]), \
            f"{d} is more than a call of core.array_ops.{name}"
