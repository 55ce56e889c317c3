"""Model checkpoints: safetensors weights with the model's JSON metadata, and a loader for the
official Faster VoxelPose ``.pth.tar`` state dicts.

A checkpoint is one ``.safetensors`` file. Its header metadata holds, under
``"fastervoxelpose"``, a JSON document with the format version, the :class:`ModelConfig` (which
carries the skeleton name, joints, capture space, cube and heatmap geometry) and any user extras.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from ..core.config import ModelConfig
from ..models import FasterVoxelPose

__all__ = ["save_checkpoint", "load_checkpoint", "read_checkpoint_metadata", "official_to_model_state_dict",
           "load_official_state_dict", "with_coverage_input", "narrowed_state_dict", "OFFICIAL_KEY_MAP"]

FORMAT = "fastervoxelpose.checkpoint/1"
_METADATA_KEY = "fastervoxelpose"


def save_checkpoint(model: FasterVoxelPose, path: str | Path, extra: Mapping[str, Any] | None = None) -> None:
    """Writes ``model``'s parameters and buffers (BN statistics included) and its config.

    Args:
        extra: JSON-serialisable user metadata (epoch, metrics, ...), returned by
            :func:`read_checkpoint_metadata`.
    """
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    doc = {"format": FORMAT, "config": model.config.to_dict(), "extra": dict(extra or {})}
    save_file(state, str(path), metadata={_METADATA_KEY: json.dumps(doc)})


def training_init(extra: Mapping[str, Any]) -> Any:
    """The ``model.init`` (the weights its training started from) of a checkpoint's ``extra``
    metadata, None when it has none."""
    return ((extra.get("training_config") or {}).get("model") or {}).get("init")


#: The bird's-eye network's first convolution: the one layer that ``coverage_input`` widens.
DETECTOR_INPUT_KEY = "birds_eye.trunk.0.0.weight"


def with_coverage_input(state: Mapping[str, torch.Tensor], config: ModelConfig) -> dict[str, torch.Tensor]:
    """The weights of a model without ``coverage_input`` for ``config``, the same networks with it:
    the first convolution of the bird's-eye network gets zero weights for the coverage channels,
    so the widened model computes exactly what the given one did until training moves them."""
    if not config.coverage_input:
        raise ValueError("config: expected coverage_input=True (the model the weights are widened for)")
    weight = state[DETECTOR_INPUT_KEY]
    if weight.shape[1] != config.num_joints:
        raise ValueError(f"state: expected {DETECTOR_INPUT_KEY} with {config.num_joints} input channels (one per "
                         f"joint, no coverage input), got shape {tuple(weight.shape)}")
    extra = weight.new_zeros((weight.shape[0], config.detector_channels - config.num_joints, *weight.shape[2:]))
    return {**state, DETECTOR_INPUT_KEY: torch.cat([weight, extra], dim=1)}


def narrowed_state_dict(wide: Mapping[str, torch.Tensor], narrow: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The weights of a wider model (``wide``: e.g. the reference's 32-wide networks) cut down to
    the shapes of ``narrow`` (the state dict of a model with smaller ``detector_width``,
    ``joint_width`` or ``weight_width``): a warm start for the narrow model's training.

    Every channel dimension that is smaller in ``narrow`` keeps a subset of the wide model's
    channels. Layers joined by a residual sum or a skip addition must keep the *same* channels, and
    such layers always have the same channel count; so one subset is chosen per (wide, narrow)
    channel count and used for every tensor dimension of that count, which keeps every residual
    sum consistent without tracing the graph. The subset: the channels whose batch-norm scales
    (``|gamma|``, each layer's divided by its mean) sum highest over the layers of that count.
    The narrowed networks compute something close to, not equal to, the wide ones; training
    recovers the rest (docs/MODEL_ZOO.md, "A network sized for the CPU").

    Raises:
        ValueError: a key of one dict missing from the other, or a dimension larger in ``narrow``.
    """
    if set(wide) != set(narrow):
        missing = sorted(set(wide) ^ set(narrow))[:3]
        raise ValueError(f"wide: expected the same keys as the narrow model's state dict, they differ at {missing}")
    scores: dict[int, torch.Tensor] = {}
    for key, value in wide.items():
        if key.endswith(".weight") and f"{key[:-len('weight')]}running_var" in wide:  # a batch norm's gamma
            gamma = value.detach().abs().double()
            scores[gamma.numel()] = scores.get(gamma.numel(), torch.zeros_like(gamma)) + gamma / gamma.mean().clamp_min(1e-12)
    keep: dict[tuple[int, int], torch.Tensor] = {}
    out: dict[str, torch.Tensor] = {}
    for key, target in narrow.items():
        value = wide[key]
        if value.dim() != target.dim() or any(n > w for n, w in zip(target.shape, value.shape)):
            raise ValueError(f"wide: {key} has shape {tuple(value.shape)}, which cannot be narrowed to "
                             f"{tuple(target.shape)}")
        for dim, (w, n) in enumerate(zip(value.shape, target.shape)):
            if n < w:
                if (w, n) not in keep:
                    score = scores.get(w, torch.zeros(w, dtype=torch.float64))
                    # ties (no batch norm of this count) keep the first channels
                    keep[(w, n)] = torch.sort(torch.argsort(-score, stable=True)[:n]).values
                value = value.index_select(dim, keep[(w, n)].to(value.device))
        out[key] = value.clone()
    return out


def read_checkpoint_metadata(path: str | Path) -> dict[str, Any]:
    """The JSON metadata of a checkpoint: ``{"format", "config", "extra"}``."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"path: no checkpoint file {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error type for a bad header
        raise ValueError(f"path: {path} is not a readable safetensors file ({exc})") from exc
    if _METADATA_KEY not in meta:
        raise ValueError(f"path: {path} is not a fastervoxelpose checkpoint (no '{_METADATA_KEY}' metadata)")
    try:
        doc = json.loads(meta[_METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise ValueError(f"path: {path}: metadata '{_METADATA_KEY}' is not valid JSON ({exc})") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict):
        raise ValueError(f"path: {path}: metadata '{_METADATA_KEY}' lacks the field 'config'")
    if doc.get("format") != FORMAT:
        raise ValueError(f"path: {path} has format {doc.get('format')!r}, expected {FORMAT!r}")
    return doc


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> FasterVoxelPose:
    """Rebuilds the model saved by :func:`save_checkpoint` (in eval mode, on ``map_location``)."""
    doc = read_checkpoint_metadata(path)
    try:
        model = FasterVoxelPose(ModelConfig.from_dict(doc["config"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"path: {path}: field 'config' does not describe a model ({type(exc).__name__}: {exc})"
                         ) from exc
    state = {}
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            for key in f.keys():
                state[key] = f.get_tensor(key)
    except Exception as exc:  # truncated or corrupted tensor data
        raise ValueError(f"path: {path}: unreadable tensor data ({exc})") from exc
    expected = model.state_dict()
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing:
        raise ValueError(f"path: {path}: missing tensors {missing[:5]} for the model its config describes")
    if unexpected:
        raise ValueError(f"path: {path}: unexpected tensors {unexpected[:5]} for the model its config describes")
    for key, tensor in state.items():
        if tensor.shape != expected[key].shape:
            raise ValueError(f"path: {path}: tensor '{key}' has shape {tuple(tensor.shape)}, expected "
                             f"{tuple(expected[key].shape)} for the model its config describes")
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise ValueError(f"path: {path}: tensor '{key}' holds {bad} NaN or inf values (a diverged training run?); "
                             "these weights cannot give poses")
    model.load_state_dict(state, strict=True)
    return model.to(map_location).eval()


# --- the official layout --------------------------------------------------------------------------
#: Our key prefix -> the official one, per network (first match wins; see the module docstring
#: of :func:`official_to_model_state_dict`).
_NETWORK_PREFIXES = (
    ("birds_eye.heatmap_head.", "pose_net.center_net.hm."),
    ("birds_eye.size_head.", "pose_net.center_net.wh."),
    ("birds_eye.offset_head.", "pose_net.center_net.reg."),
    ("birds_eye.trunk.", "pose_net.center_net."),
    ("height.output.", "pose_net.c2c_net.output_layer."),
    ("height.trunk.", "pose_net.c2c_net."),
    ("plane_net.output.", "joint_net.conv_net.output_layer."),
    ("plane_net.trunk.", "joint_net.conv_net."),
    ("weight_net.features.0.", "joint_net.weight_net.conv.0."),
    ("weight_net.features.1.", "joint_net.weight_net.conv.1."),
    ("weight_net.score.0.", "joint_net.weight_net.output.0."),
    ("weight_net.score.2.", "joint_net.weight_net.output.2."),
)

#: Inside a trunk: our module path -> the official one (applied to the part after the prefix).
_TRUNK_PATHS = (
    (r"^0\.(\d)\.", r"front_layers.0.block.\1."),                       # Basic(J, 16, 7)
    (r"^1\.", "front_layers.1."),                                       # Res(16, 32)
    (r"^2\.skip1\.", "encoder_decoder.skip_res1."),
    (r"^2\.down1\.1\.", "encoder_decoder.encoder_res1."),
    (r"^2\.skip2\.", "encoder_decoder.skip_res2."),
    (r"^2\.down2\.1\.", "encoder_decoder.encoder_res2."),
    (r"^2\.middle\.0\.", "encoder_decoder.mid_res."),
    (r"^2\.middle\.1\.", "encoder_decoder.decoder_res2."),
    (r"^2\.up2\.(\d)\.", r"encoder_decoder.decoder_upsample2.block.\1."),
    (r"^2\.decode1\.", "encoder_decoder.decoder_res1."),
    (r"^2\.up1\.(\d)\.", r"encoder_decoder.decoder_upsample1.block.\1."),
)

#: Inside a residual block: ours -> official.
_RES_PATHS = ((r"(^|\.)body\.", r"\1res_branch."), (r"(^|\.)skip\.", r"\1skip_con."))

#: Human-readable summary of the mapping (documentation and error messages).
OFFICIAL_KEY_MAP = {
    "pose_net.center_net.{front_layers,encoder_decoder}.*": "birds_eye.trunk.*",
    "pose_net.center_net.hm.{0,2}.*": "birds_eye.heatmap_head.{0,2}.*",
    "pose_net.center_net.wh.{0,2}.*": "birds_eye.size_head.{0,2}.*",
    "pose_net.center_net.reg.{0,2}.*": "birds_eye.offset_head.{0,2}.* (absent in the released code)",
    "pose_net.c2c_net.{front_layers,encoder_decoder}.*": "height.trunk.*",
    "pose_net.c2c_net.output_layer.*": "height.output.*",
    "joint_net.conv_net.{front_layers,encoder_decoder}.*": "plane_net.trunk.*",
    "joint_net.conv_net.output_layer.*": "plane_net.output.*",
    "joint_net.weight_net.conv.{0,1}.*": "weight_net.features.{0,1}.* (conv, BN)",
    "joint_net.weight_net.output.{0,2}.*": "weight_net.score.{0,2}.* (Linear 32->64, Linear 64->1)",
    "front_layers.0.block.{0,1}": "trunk.0.{0,1} (Basic: conv, BN)",
    "front_layers.1 / encoder_decoder.*_res*": "trunk.1 / trunk.2.* (Res: res_branch.{0,1,3,4} = body, "
                                                "skip_con.{0,1} = skip)",
    "encoder_decoder.{skip_res1, encoder_res1, skip_res2, encoder_res2, mid_res, decoder_res2, "
    "decoder_upsample2.block, decoder_res1, decoder_upsample1.block}":
        "trunk.2.{skip1, down1.1, skip2, down2.1, middle.0, middle.1, up2, decode1, up1}",
}


def _official_key(key: str) -> str:
    for ours, theirs in _NETWORK_PREFIXES:
        if key.startswith(ours):
            rest = key[len(ours):]
            if ours.endswith("trunk."):
                for pattern, repl in _TRUNK_PATHS:
                    if re.match(pattern, rest):
                        rest = re.sub(pattern, repl, rest, count=1)
                        break
                else:
                    raise KeyError(key)
                for pattern, repl in _RES_PATHS:
                    rest = re.sub(pattern, repl, rest)
            return theirs + rest
    raise KeyError(key)


def official_to_model_state_dict(model: FasterVoxelPose, official: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Renames an official-layout state dict to ``model``'s keys.

    The official layout was **derived from the architecture described in
    docs/METHOD.md §4-§5 and the VoxelPose module naming, not read from the official
    code**: it assumes a top-level ``FasterVoxelPoseNet`` with ``pose_net`` (HDN: ``center_net``,
    ``c2c_net``) and ``joint_net`` (JLN: ``conv_net`` = P2PNet, ``weight_net``), VoxelPose-style
    blocks (``front_layers``, ``encoder_decoder.{skip_res1, encoder_res1, ...}``, ``res_branch``,
    ``skip_con``, ``block``) and CenterNet-style heads (``hm``, ``wh``, ``reg``); see
    :data:`OFFICIAL_KEY_MAP`. Accepted wrappers: a ``{"state_dict": ...}`` checkpoint, a
    ``module.`` prefix (DataParallel); ``backbone.*`` keys (the 2D network) are dropped. A key
    the mapping does not know, or a missing or mis-shaped tensor, raises ``ValueError``.
    """
    if "state_dict" in official and isinstance(official["state_dict"], Mapping):
        official = official["state_dict"]
    cleaned = {}
    for key, value in official.items():
        key = key[len("module."):] if key.startswith("module.") else key
        if key.startswith("backbone."):
            continue
        cleaned[key] = value
    ours = model.state_dict()
    out, used = {}, set()
    for key, reference in ours.items():
        theirs = _official_key(key)
        if theirs not in cleaned:
            if key.endswith("num_batches_tracked"):
                out[key] = reference.clone()
                continue
            raise ValueError(f"official: missing key {theirs!r} (for {key!r})")
        value = torch.as_tensor(cleaned[theirs])
        if value.shape != reference.shape:
            raise ValueError(f"official: {theirs!r} has shape {tuple(value.shape)}, expected {tuple(reference.shape)}"
                             f" for {key!r}")
        out[key] = value.to(reference.dtype)
        used.add(theirs)
    unknown = sorted(set(cleaned) - used)
    if unknown:
        raise ValueError(f"official: {len(unknown)} keys the mapping does not know, e.g. {unknown[:5]}")
    return out


def load_official_state_dict(model: FasterVoxelPose, source: str | Path | Mapping[str, torch.Tensor]) -> FasterVoxelPose:
    """Loads official weights (a ``.pth.tar`` path or an already loaded dict) into ``model``,
    which must be built with the matching config (``offset_head=False`` for the released code).
    See :func:`official_to_model_state_dict` for the assumed layout. Returns ``model``."""
    state = torch.load(str(source), map_location="cpu", weights_only=True) if isinstance(source, (str, Path)) else source
    model.load_state_dict(official_to_model_state_dict(model, state), strict=True)
    return model
