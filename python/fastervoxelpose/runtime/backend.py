"""Which backend runs the networks, chosen at run time from the machine, and the cache of the ONNX
exports that the onnxruntime backend runs.

Measured (docs/PERFORMANCE.md): on an Intel Xeon with AMX, torch with bf16 CNNs ran 2.0-2.4x its
fp32; on an AVX2-only AMD EPYC (Zen 3), bf16 ran 6-7x *slower* than fp32, and onnxruntime ran the
same fp32 networks 1.2-2.0x faster than torch (`fastervoxelpose bench onnx`); on an AMD EPYC with
AVX-512 BF16 but no AMX (Zen 5), torch's bf16 ran 1.2-1.5x its fp32 and onnxruntime's fp32 was
faster still (`infer` on the Pose2Sim trial, one thread: 29 against 24-28 frames/s). So with AMX
the networks run in torch with bf16 autocast; on any other CPU in onnxruntime where it is
installed, else in torch, with bf16 autocast where the CPU has AVX-512 BF16; on a GPU in torch.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import logging
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from .. import __version__
from ..core.cpu import cpu_flags, cpu_model, has_native_bf16
from ..models import FasterVoxelPose
from .export import ONNX_GRAPH_REVISION, export_onnx

__all__ = ["BackendChoice", "choose_backend", "onnx_cache_dir", "cached_onnx_export"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BackendChoice:
    """``backend`` (``"torch"`` or ``"onnx"``), ``bf16`` (torch's bf16 autocast of the CNNs) and
    the ``reason``, in words, for the run's header."""

    backend: str
    bf16: bool
    reason: str


def choose_backend(device: str = "cpu", flags: set[str] | None = None,
                   onnxruntime_installed: bool | None = None) -> BackendChoice:
    """The backend for a run on ``device`` (see the module docstring).

    Args:
        device: ``"cpu"`` or a torch CUDA device.
        flags: the CPU's flags (default: this CPU's, :func:`fastervoxelpose.core.cpu.cpu_flags`).
        onnxruntime_installed: default: whether ``onnxruntime`` imports here.
    """
    if not str(device).startswith("cpu"):
        return BackendChoice("torch", False, f"device {device}: the networks in torch")
    flags = cpu_flags() if flags is None else flags
    if "amx_bf16" in flags:
        return BackendChoice("torch", True, f"{cpu_model()} has AMX: torch with bf16 CNNs, 2.0-2.4x its fp32 "
                             "on such a CPU")
    if onnxruntime_installed is None:
        onnxruntime_installed = importlib.util.find_spec("onnxruntime") is not None
    bf16 = has_native_bf16(flags)
    if onnxruntime_installed:
        why = ("AVX-512 BF16 but no AMX: onnxruntime fp32, faster than torch's bf16 on such a CPU"
               if bf16 else "no native bf16: onnxruntime fp32, 1.2-2.0x torch fp32 on an AVX2 CPU")
        return BackendChoice("onnx", False, f"{cpu_model()} has {why} (--backend torch to compare)")
    if bf16:
        return BackendChoice("torch", True, f"{cpu_model()} has AVX-512 BF16 and onnxruntime is not installed: "
                             "torch with bf16 CNNs, 1.2-1.5x its fp32 on such a CPU (pip install onnxruntime: "
                             "faster still)")
    return BackendChoice("torch", False, f"{cpu_model()} has no native bf16 and onnxruntime is not installed: "
                         "torch fp32 (pip install onnxruntime: 1.2-2.0x on an AVX2 CPU)")


def onnx_cache_dir() -> Path:
    """Where exports are kept: ``$FASTERVOXELPOSE_CACHE``, else ``$XDG_CACHE_HOME/fastervoxelpose``,
    else ``~/.cache/fastervoxelpose``; the ``onnx`` folder in it."""
    root = os.environ.get("FASTERVOXELPOSE_CACHE")
    if not root:
        root = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fastervoxelpose")
    return Path(root) / "onnx"


def _export_key(model: FasterVoxelPose) -> str:
    """A digest of what the export depends on: the weights, the config, this package's version and
    the revision of the exported graphs."""
    digest = hashlib.sha256(f"{__version__} graph {ONNX_GRAPH_REVISION}".encode())
    digest.update(json.dumps(asdict(model.config), sort_keys=True, default=str).encode())
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:24]


def cached_onnx_export(model: FasterVoxelPose) -> tuple[Path, bool]:
    """The folder of ``model``'s ONNX export (:func:`~fastervoxelpose.runtime.export.export_onnx`)
    in :func:`onnx_cache_dir`, written on first use (into a temporary folder, then renamed: an
    interrupted export leaves nothing half-written); keyed by the weights and the config, so it
    is never stale. Where the cache cannot be written, a temporary folder (removed at exit).

    Returns:
        (the folder, whether it was already there).
    """
    folder = onnx_cache_dir() / _export_key(model)
    if (folder / "config.json").exists():
        return folder, True
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=folder.parent))
    except OSError as exc:
        log.warning("onnx: the export cache %s cannot be written (%s); exporting to a temporary folder",
                    folder.parent, exc)
        tmp = Path(tempfile.mkdtemp(prefix="fastervoxelpose-onnx-"))
        import atexit
        atexit.register(shutil.rmtree, tmp, True)
        export_onnx(model, tmp)
        return tmp, False
    try:
        export_onnx(model, tmp)
        os.replace(tmp, folder)
    except OSError:
        if not (folder / "config.json").exists():  # not another process's export that won the race
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder, False
