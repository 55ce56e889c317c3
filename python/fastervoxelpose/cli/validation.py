"""Checks of command-line options and output paths, run before any work starts.

Every function raises ``ValueError`` naming the option, what was expected and what came (the
CLI prints it as one line and exits 2). Used by ``infer`` (:mod:`fastervoxelpose.cli.infer`);
the helpers are generic so other commands can use them too.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from ..core.heatmap_render import MAX_SIGMA
from ..core.validation import read_yaml_mapping

__all__ = ["given_options", "read_yaml_options", "typed_option", "check_count", "check_finite",
           "check_infer_options", "check_output_path", "check_device", "PendingFile"]


def given_options(add_arguments: Callable[[argparse.ArgumentParser], None], argv: Sequence[str]) -> set[str]:
    """The ``dest`` names of the options written in ``argv`` (a command's arguments), whatever
    their value: an option given with its default value still counts as given, so that a
    ``--config`` file does not override it."""
    probe = argparse.ArgumentParser(add_help=False)
    add_arguments(probe)
    for action in probe._actions:
        action.default = argparse.SUPPRESS
        action.required = False
    namespace, _ = probe.parse_known_args(list(argv))
    return set(vars(namespace))


def read_yaml_options(path: str | Path, option: str = "--config") -> dict[str, Any]:
    """A YAML mapping of option names to values.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not YAML (with the line), or not a mapping.
    """
    return read_yaml_mapping(path, option, "a mapping of option names to values")


def typed_option(action: argparse.Action, value: Any, where: str) -> Any:
    """``value`` (from a YAML file) converted as the command line would convert it: ``action``'s
    type per element, its element count (``nargs``) and its choices.

    Raises:
        ValueError: naming ``where`` (e.g. ``--config: infer.yaml: sigma``).
    """
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    nargs = action.nargs
    many = nargs not in (None, "?")
    items = list(value) if many and isinstance(value, (list, tuple)) else [value]
    if isinstance(nargs, int) and len(items) != nargs:
        raise ValueError(f"{where}: expected a list of {nargs} values, got {value!r}")
    if nargs == "+" and not items:
        raise ValueError(f"{where}: expected at least one value, got {value!r}")
    out = []
    for item in items:
        if isinstance(item, (dict, list, tuple)) or item is None:
            raise ValueError(f"{where}: expected {'a list of ' if many else ''}"
                             f"{getattr(action.type, '__name__', 'text')} values, got {value!r}")
        converted: Any = item
        kind: Any = action.type
        if callable(kind):
            if kind in (int, float) and isinstance(item, bool):
                raise ValueError(f"{where}: expected a number, got {item!r}")
            try:
                converted = kind(item)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: expected {getattr(kind, '__name__', 'a value')}, got {item!r}") from None
            if kind is int and isinstance(item, float) and item != converted:
                raise ValueError(f"{where}: expected a whole number, got {item!r}")
        elif not isinstance(item, (str, int, float)):
            raise ValueError(f"{where}: expected text, got {item!r}")
        else:
            converted = str(item) if not isinstance(item, bool) else item
        if action.choices is not None and converted not in action.choices:
            raise ValueError(f"{where}: expected one of {list(action.choices)}, got {item!r}")
        out.append(converted)
    return out if many else out[0]


def check_count(option: str, value: int | None, minimum: int) -> None:
    """``value`` is None (not given) or a whole number >= ``minimum``."""
    if value is not None and value < minimum:
        raise ValueError(f"{option}: expected a whole number >= {minimum}, got {value}")


def check_finite(option: str, value: float | Sequence[float] | None, low: float = -math.inf,
                 high: float = math.inf, low_open: bool = False) -> None:
    """Each value (one or a sequence) is finite and in ``[low, high]`` (``(low, high]`` with
    ``low_open``)."""
    if value is None:
        return
    values: list[float] = list(value) if isinstance(value, (list, tuple)) else [value]  # type: ignore[list-item]
    for v in values:
        ok = math.isfinite(v) and (v > low if low_open else v >= low) and v <= high
        if not ok:
            bounds = f"{'(' if low_open else '['}{low:g}, {high:g}]" if math.isfinite(low) or math.isfinite(high) else ""
            raise ValueError(f"{option}: expected a finite number{' in ' + bounds if bounds else ''}, got "
                             f"{' '.join(f'{x:g}' for x in values)}")


#: The smallest capture-space side accepted, mm: below it the space is almost surely in metres.
MIN_SPACE_SIDE_MM = 100.0
#: The largest capture-space side accepted, mm (a 200 m stadium).
MAX_SPACE_SIDE_MM = 200_000.0


def check_infer_options(args: argparse.Namespace) -> None:
    """The numeric options of ``infer``.

    Raises:
        ValueError: naming the first option that cannot be right.
    """
    check_count("--max-frames", args.max_frames, 1)
    check_count("--threads", args.threads, 1)
    check_count("--picture-every", args.picture_every, 0)
    check_count("--track-min-hits", args.track_min_hits, 1)
    check_count("--track-max-misses", args.track_max_misses, 0)
    check_finite("--sigma", args.sigma, 0.0, MAX_SIGMA, low_open=True)
    check_finite("--min-score", args.min_score)
    check_finite("--keypoint-min-score", args.keypoint_min_score, 0.0, 1.0)
    if args.first is not None and args.last is not None and args.first > args.last:
        raise ValueError(f"--first / --last: expected first <= last, got {args.first} > {args.last}")
    check_finite("--space-center", args.space_center)
    if args.space_size is not None:
        check_finite("--space-size", args.space_size, 0.0, low_open=True)
        small = min(args.space_size)
        if small < MIN_SPACE_SIDE_MM:
            raise ValueError(f"--space-size: expected millimetres (each side >= {MIN_SPACE_SIDE_MM:g} mm), got "
                             f"{' '.join(f'{x:g}' for x in args.space_size)}"
                             + (" (metres? multiply by 1000)" if small < 50 else ""))
        if max(args.space_size) > MAX_SPACE_SIDE_MM:
            raise ValueError(f"--space-size: expected millimetres (each side <= {MAX_SPACE_SIDE_MM:g} mm), got "
                             f"{' '.join(f'{x:g}' for x in args.space_size)}")
    if args.image_size is not None and min(args.image_size) < 1:
        raise ValueError(f"--image-size: expected a width and a height >= 1 px, got {args.image_size}")


def check_output_path(option: str, path: str | Path, inputs: Iterable[tuple[str, str | Path]] = (),
                      input_folders: Iterable[tuple[str, str | Path]] = ()) -> Path:
    """An output file that can be written without touching an input: not a folder, not under a
    file, not one of ``inputs`` (``(option, path)``), not inside one of ``input_folders``.
    Creates missing parent folders. Returns the path.

    Raises:
        ValueError: naming ``option`` and the reason.
    """
    p = Path(path)
    if str(path).endswith(os.sep) or p.is_dir():
        raise ValueError(f"{option}: {path} is a folder; expected a file path")
    resolved = p.resolve()
    for name, other in inputs:
        if other and Path(other).exists() and Path(other).resolve() == resolved:
            raise ValueError(f"{option}: {path} is the input of {name}; writing it would destroy that input")
    for name, folder in input_folders:
        if folder and Path(folder).is_dir() and Path(folder).resolve() in resolved.parents:
            raise ValueError(f"{option}: {path} lies inside the input folder of {name} ({folder})")
    for parent in reversed(resolved.parents):
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{option}: {path}: {parent} is a file, not a folder")
    if p.exists() and not p.is_file():
        return p  # a device or a pipe (/dev/stdout): written directly
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{option}: {path}: cannot create its folder ({exc.strerror or exc})") from None
    if not os.access(p.parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{option}: {path}: not writable (permission denied)")
    return p


def check_device(device: str) -> str:
    """A torch ``device`` string that this machine can use (``cpu``, ``cuda``, ``cuda:N``, ``mps``).

    Raises:
        ValueError: a malformed device, or a GPU that is not there.
    """
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"--device: expected cpu, cuda or cuda:N, got {device!r} ({exc})") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise ValueError(f"--device: {device} needs a CUDA GPU, but {why} (use --device cpu)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"--device: {device}: this machine has {torch.cuda.device_count()} CUDA GPUs")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"--device: {device}: MPS is not available on this machine (use --device cpu)")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"--device: expected cpu, cuda or cuda:N, got {device!r}")
    return device


class PendingFile:
    """An output written to a temporary file next to ``path`` (``.<name>.partial-<pid>``) and
    renamed over ``path`` by :meth:`commit` (a POSIX rename is atomic: a reader sees the old file
    or the new one, never a mix); :meth:`discard` removes it, leaving an existing ``path``
    untouched. A ``path`` that is a device or a pipe (``/dev/stdout``) is written directly."""

    def __init__(self, path: str | Path, option: str):
        self.path = Path(path)
        self.option = option
        self.direct = self.path.exists() and not self.path.is_file()
        self.temp = self.path if self.direct else self.path.with_name(f".{self.path.name}.partial-{os.getpid()}")
        if not self.direct:
            try:
                self.temp.touch()
            except OSError as exc:
                raise ValueError(f"{option}: {path}: cannot write next to it ({exc.strerror or exc})") from None

    def commit(self) -> None:
        if not self.direct:
            os.replace(self.temp, self.path)

    def discard(self) -> None:
        if not self.direct:
            self.temp.unlink(missing_ok=True)
