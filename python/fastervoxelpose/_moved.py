"""The import paths of the flat layout before issue 18, kept working for users (docs/ARCHITECTURE.md).

Each old path in :data:`MOVED` is the very module at its new path (``fastervoxelpose.zoo is
fastervoxelpose.runtime.zoo``), so patching or importing either name reaches the same code. New code
imports the new paths; nothing inside the package uses the old ones."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

#: old dotted path -> the module that now holds its code
MOVED: dict[str, str] = {
    "fastervoxelpose.allocator": "fastervoxelpose.core.allocator",
    "fastervoxelpose.backbone": "fastervoxelpose.models.backbone",
    "fastervoxelpose.cameras": "fastervoxelpose.core.cameras",
    "fastervoxelpose.checkpoints": "fastervoxelpose.io.checkpoints",
    "fastervoxelpose.config": "fastervoxelpose.core.config",
    "fastervoxelpose.coverage": "fastervoxelpose.core.coverage",
    "fastervoxelpose.geometry": "fastervoxelpose.core.geometry",
    "fastervoxelpose.inference": "fastervoxelpose.runtime.inference",
    "fastervoxelpose.keypoints": "fastervoxelpose.io.keypoints",
    "fastervoxelpose.metrics": "fastervoxelpose.evaluation.metrics",
    "fastervoxelpose.onnx_backend": "fastervoxelpose.runtime.onnx",
    "fastervoxelpose.pipeline": "fastervoxelpose.runtime.pipeline",
    "fastervoxelpose.recording": "fastervoxelpose.video.recording",
    "fastervoxelpose.rig_check": "fastervoxelpose.rigs.check",
    "fastervoxelpose.rig_formats": "fastervoxelpose.rigs.formats",
    "fastervoxelpose.skeletons": "fastervoxelpose.core.skeletons",
    "fastervoxelpose.smoothing": "fastervoxelpose.tracking.smoothing",
    "fastervoxelpose.space": "fastervoxelpose.core.space",
    "fastervoxelpose.synthetic": "fastervoxelpose.datasets.synthetic",
    "fastervoxelpose.threading_defaults": "fastervoxelpose.core.threading_defaults",
    "fastervoxelpose.tracking_eval": "fastervoxelpose.evaluation.tracking",
    "fastervoxelpose.training.allocator": "fastervoxelpose.core.allocator",
    "fastervoxelpose.trajectories": "fastervoxelpose.tracking.trajectories",
    "fastervoxelpose.viz": "fastervoxelpose.video.pictures",
    "fastervoxelpose.zoo": "fastervoxelpose.runtime.zoo",
}

#: old paths that ran as ``python -m`` programs -> the command that does it now
PROGRAMS: dict[str, str] = {
    "fastervoxelpose.zoo": "fastervoxelpose ship RUN_DIR NAME",
    "fastervoxelpose.pipeline": "fastervoxelpose bench pipeline",
    "fastervoxelpose.onnx_backend": "fastervoxelpose bench onnx",
    "fastervoxelpose.tracking_eval": "fastervoxelpose track-eval",
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old path in :data:`MOVED` and loads it as the module at the new path."""

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        module = importlib.import_module(MOVED[spec.name])
        self._own_spec = module.__spec__
        return module

    def get_code(self, fullname: str) -> None:
        """``python -m OLD_PATH``: says which command runs the program now."""
        command = PROGRAMS.get(fullname, "fastervoxelpose --help")
        raise ImportError(f"{fullname} is {MOVED[fullname]} now; run '{command}'")

    def exec_module(self, module: ModuleType) -> None:
        # the import system has stamped the alias spec on the module: give it its own back
        module.__spec__ = self._own_spec


def install() -> None:
    """Puts the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(finder, _Alias) for finder in sys.meta_path):
        sys.meta_path.append(_Alias())
