"""Argument checks shared by the public API: every failure names the argument, what was
expected and what came."""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

import numpy as np


def as_float_array(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (None = any length)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers of shape {_shape_text(shape)}, got {type(value).__name__}") from exc
    check_shape(array, name, shape)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got {array.ravel()[~np.isfinite(array.ravel())][:3]}")
    return array


def check_shape(array: np.ndarray, name: str, shape: tuple[int | None, ...]) -> None:
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        raise ValueError(f"{name}: expected shape {_shape_text(shape)}, got {tuple(array.shape)}")


def positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


_F = TypeVar("_F", bound=Callable[..., Any])


def names_the_file(paths: int = 1) -> Callable[[_F], _F]:
    """Decorator for file readers whose first ``paths`` arguments are file paths: any error that
    malformed content raises inside (a wrong type, a missing key, bad bytes, a parser's own
    exception) comes out as a ``ValueError`` naming the file; errors that already name it pass
    unchanged, and so do ``OSError`` (a missing or unreadable file names itself)."""

    def decorate(func: _F) -> _F:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return func(*args, **kwargs)
            except OSError:
                raise
            except Exception as exc:
                names = [str(a) for a in args[:paths]]
                if isinstance(exc, ValueError) and any(n in str(exc) for n in names):
                    raise
                kind = "" if isinstance(exc, ValueError) else f"{type(exc).__name__}: "
                raise ValueError(f"{' / '.join(names)}: malformed content ({kind}{exc})") from exc

        return wrapper  # type: ignore[return-value]

    return decorate


def read_yaml_mapping(path: str | Path, label: str, expected: str = "a mapping") -> dict[str, Any]:
    """The YAML mapping in the file at ``path`` (``{}`` for an empty file).

    Args:
        path: the file.
        label: what names the file in messages (an option such as ``--config``, or ``config``).
        expected: what the top level should be, for the message when it is not a mapping.

    Raises:
        FileNotFoundError: no such file, or not a file.
        ValueError: not UTF-8 text, not YAML (with the line and column), or not a mapping.
    """
    import yaml  # type: ignore[import-untyped]

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{label}: {p} {'is not a file' if p.exists() else 'does not exist'}")
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{label}: {p}: expected a YAML text file, got bytes that are not UTF-8") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ValueError(f"{label}: {p}: not valid YAML{where} ({problem})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f"{label}: {p}: expected {expected}, got {type(doc).__name__}")
    return doc


@contextlib.contextmanager
def argument_names(names: dict[str, str]) -> Iterator[None]:
    """Re-raises a library error under the caller's names for its arguments.

    Library errors start with the argument's name (``"path: ... does not exist"``) and name other
    arguments in parentheses (``"... (pattern)"``); a caller that took the values under other
    names (``--rig`` on the command line, ``data.rig`` in a training config) wraps the call:
    ``with argument_names({"path": "--rig"}): load_rig(...)``.

    Args:
        names: library argument name -> the caller's name for it.

    Raises:
        ValueError, OSError: the error raised inside the block, with the names replaced.
    """
    try:
        yield
    except (ValueError, OSError) as exc:
        message = str(exc)
        for library, caller in names.items():
            if message.startswith(library + ":"):
                message = caller + message[len(library):]
            message = message.replace(f"({library})", f"({caller})")
        if message == str(exc):
            raise
        raise type(exc)(message) from exc
