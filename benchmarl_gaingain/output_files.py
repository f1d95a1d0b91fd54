"""Writing results and policies: never over an earlier run unless asked, never half a file.

Every command that writes a results or policy folder claims it first with
:func:`claim_output_dir`, which refuses a folder that already holds what the command would write
unless the user passed ``--overwrite``. Files are then written through :func:`atomic_path`: into
a temporary file beside the target, renamed over it only once complete, so an interrupted
command leaves either the old file or the new one, never a truncated one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator, List, Mapping, Optional, Sequence

import numpy as np


class OutputExistsError(FileExistsError):
    """An output folder already holds results that a command would replace."""


def claim_output_dir(folder: Path, overwrite: bool, names: Optional[Iterable[str]] = None) -> Path:
    """Creates ``folder`` and returns it. When it already holds any of ``names`` (any file at all
    when ``names`` is None) and ``overwrite`` is false, raises :class:`OutputExistsError`
    naming the folder, the files and the two ways out."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"output folder {folder} exists and is not a folder")
    if folder.is_dir() and not overwrite:
        present = sorted(p.name for p in folder.iterdir()) if names is None else sorted(
            name for name in names if (folder / name).exists()
        )
        if present:
            shown = ", ".join(present[:5]) + (", ..." if len(present) > 5 else "")
            raise OutputExistsError(
                f"output folder {folder} already holds {shown}; pass --overwrite to replace "
                "them, or choose another output folder"
            )
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` to write to; on success it replaces ``path`` in
    one rename, on any error it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".partial{path.suffix}")
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp's 0600 would make results private
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as temporary:
        temporary.write_text(text)
    return Path(path)


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, inf) as None, numpy scalars and arrays as
    Python values: strict JSON has no NaN, and readers other than Python's reject it."""
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, content: Any) -> Path:
    """Strict JSON (non-finite numbers as null), indented, written atomically."""
    return write_text(path, json.dumps(json_safe(content), indent=2, allow_nan=False) + "\n")


@contextlib.contextmanager
def atomic_paths(paths: Iterable[Path]) -> Iterator[List[Path]]:
    """:func:`atomic_path` for a set of files that belong together (a team's policies, an
    agent's .pt/.onnx/.json): yields a temporary path beside each; they replace their targets
    one right after the other once all are written, and on any error none does."""
    with contextlib.ExitStack() as stack:
        yield [stack.enter_context(atomic_path(path)) for path in paths]


def int_at_least(minimum: int):
    """An argparse type: an integer of at least ``minimum``, refused by name otherwise."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value}: expected an integer of at least {minimum}")
        return value

    return parse


def positive_float(text: str) -> float:
    """An argparse type: a finite number above 0, refused by name otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"{value}: expected a finite number above 0")
    return value


def refuse_unread_options(
    parser: argparse.ArgumentParser,
    given: Mapping[str, bool],
    readers: Mapping[str, Sequence[str]],
    chosen: Sequence[str],
    kind: str,
) -> None:
    """``parser.error`` for the first option the user gave (``given``: option -> whether it was
    passed) that none of ``chosen`` reads, so that an option the run would ignore is refused by
    name instead. ``readers`` maps each option to what reads it (its methods, its experiments:
    ``kind``, for the message)."""
    for flag, is_given in given.items():
        if is_given and not set(readers[flag]) & set(chosen):
            parser.error(f"{flag} is read by the {kind} {', '.join(readers[flag])} only; not by {' '.join(chosen)}")
