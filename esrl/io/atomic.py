"""Crash-safe JSON files: a reader sees either the old content or the new one, never a mix.

``write_json_atomic`` writes to a temporary file in the target's directory, fsyncs it and
renames it over the target with ``os.replace`` (atomic on POSIX and on Windows for files on one
volume); the directory is then fsynced (best effort) so the rename itself survives a power cut.
If anything fails before the rename, the temporary file is removed and the old file is intact.

JSON conversion (``to_jsonable``):
- numpy scalars become Python scalars, numpy arrays nested lists, tuples lists,
  ``pathlib.Path`` a string, dataclass instances dicts; dict keys are turned into strings.
- Non-finite floats, which strict JSON cannot hold, are written as the strings ``"NaN"``,
  ``"Infinity"`` and ``"-Infinity"`` (the spellings JavaScript and Python's ``float()`` use).
  The same convention is used in the MCAP trajectory logs (:mod:`esrl.io.mcap_log`).
  ``read_json`` turns exactly these three strings back into floats unless ``nonfinite=False``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

NONFINITE_STRINGS = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def encode_float(x: float) -> float | str:
    """A float as JSON value: itself when finite, else "NaN" / "Infinity" / "-Infinity"."""
    if math.isfinite(x):
        return x
    if math.isnan(x):
        return "NaN"
    return "Infinity" if x > 0 else "-Infinity"


def to_jsonable(obj: Any) -> Any:
    """Recursively convert ``obj`` into plain JSON data (see the module docstring)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return encode_float(obj)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, dict):
        return {_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    raise TypeError(f"cannot write {type(obj).__name__} to JSON: {obj!r:.80}")


def _key(k: Any) -> str:
    if isinstance(k, str):
        return k
    if isinstance(k, np.generic):
        k = k.item()
    if isinstance(k, (bool, int, float)) or k is None:
        return json.dumps(k) if not isinstance(k, float) else str(encode_float(k))
    raise TypeError(f"cannot use {type(k).__name__} as a JSON object key: {k!r:.80}")


def decode_nonfinite(obj: Any) -> Any:
    """Inverse of the non-finite convention: "NaN"/"Infinity"/"-Infinity" -> float, recursively."""
    if isinstance(obj, str):
        return NONFINITE_STRINGS.get(obj, obj)
    if isinstance(obj, list):
        return [decode_nonfinite(v) for v in obj]
    if isinstance(obj, dict):
        return {k: decode_nonfinite(v) for k, v in obj.items()}
    return obj


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name!r}")


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int | None = 2,
                      sort_keys: bool = False) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically; returns the path.

    The text is produced completely before the file system is touched, so a conversion error
    leaves no trace. A new file gets mode 0o644; an existing file keeps its mode.
    """
    path = Path(path)
    text = json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    with atomic_file(path, "w", keep_permissions=True) as f:
        f.write(text)
    _fsync_directory(path.parent if str(path.parent) else Path("."))
    return path


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "wb", keep_permissions: bool = False):
    """``with atomic_file(path) as f: ...``: ``f`` is a new temporary file (a unique name in the
    target's directory, opened with ``mode``: "wb", or "w" for UTF-8 text), fsynced and renamed
    over ``path`` when the block ends without an exception, so concurrent writers and readers never
    see a half-written file (e.g. ``np.savez(f, ...)``). On an exception the temporary file is
    removed and ``path`` is untouched. The file gets mode 0o644, or the old file's permissions
    with ``keep_permissions``."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    perm = 0o644
    if keep_permissions:
        try:
            perm = path.stat().st_mode & 0o7777
        except FileNotFoundError:
            pass
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, perm)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_binary_file(path: str | os.PathLike):
    """``atomic_file(path, "wb")``."""
    return atomic_file(path, "wb")


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. Windows: directories cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_json(path: str | os.PathLike, *, nonfinite: bool = True) -> Any:
    """Parse a JSON file (data only). With ``nonfinite`` the strings "NaN", "Infinity" and
    "-Infinity" become floats. Bare ``NaN``/``Infinity`` tokens (non-standard JSON) are refused."""
    with open(path, encoding="utf-8") as f:
        data = json.load(f, parse_constant=_reject_constant)
    return decode_nonfinite(data) if nonfinite else data
