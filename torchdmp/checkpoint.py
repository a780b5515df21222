"""Crash-safe files: every write goes to a temporary file that is renamed into place.

A reader therefore sees either the previous complete file or the new complete file, never a
partial one, even when the writer is killed (SIGKILL) mid-write. A writer killed between
creating its temporary file and renaming it leaves ``.<name>.<token>.tmp`` behind;
:func:`remove_stale_temporaries` deletes those (call it where no other writer is active).

Files are created with mode ``0o666`` minus the process's umask, like ``open(path, "w")``.
torch is imported only by the functions that need it.
"""

from __future__ import annotations

import io
import json
import os
import re
import secrets
from pathlib import Path
from typing import Any

from torchdmp.exceptions import CheckpointError

#: names of the temporary files this module writes: ``.<name>.<16 hex digits>.tmp[.ext]``
_TMP_PATTERN = re.compile(r"^\..+\.[0-9a-f]{16}\.tmp(\.[A-Za-z0-9]+)?$")


def temporary_path(path: str | os.PathLike, suffix: str = "") -> Path:
    """A fresh temporary name next to ``path`` that :func:`remove_stale_temporaries` knows.

    ``suffix`` (e.g. ``".gif"``) is appended for writers that pick the format from the name.
    """
    path = Path(path)
    return path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp{suffix}")


def remove_stale_temporaries(folder: str | os.PathLike, *, recursive: bool = False) -> list[Path]:
    """Delete temporary files left in ``folder`` by writers that were killed; returns them.

    Only names made by :func:`temporary_path` are touched.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    candidates = folder.rglob(".*.tmp*") if recursive else folder.glob(".*.tmp*")
    removed = []
    for path in candidates:
        if _TMP_PATTERN.match(path.name) and path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder + rename).

    The file gets mode 0o666 & ~umask (the temporary file is created with ``os.open``, which
    applies the umask; ``tempfile.mkstemp`` would force 0o600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """JSON-encode ``obj`` (indented, keys in insertion order) and write it atomically."""
    return atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def atomic_torch_save(path: str | os.PathLike, obj: Any) -> Path:
    """``torch.save`` to ``path`` atomically."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())


def torch_load(path: str | os.PathLike, *, hint: str | None = None) -> Any:
    """Load a checkpoint written by :func:`atomic_torch_save` (trusted, local files only).

    Raises:
        CheckpointError: the file cannot be read or is not a torch checkpoint (empty,
            truncated, garbage). The message names the file, the reason, and how to go on:
            ``hint`` if given, else moving the file aside.
    """
    import torch

    path = Path(path)
    way_out = hint or f"move {path} aside (or delete it) to start afresh"
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise
    except Exception as err:  # EOFError, UnpicklingError, OSError, RuntimeError, ...
        size = path.stat().st_size if path.exists() else 0
        reason = str(err).split(". ")[0][:160]
        detail = "it is empty" if size == 0 else f"{type(err).__name__}: {reason}"
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({detail}); it may be truncated or not a "
            f"torchdmp checkpoint; {way_out}"
        ) from err
