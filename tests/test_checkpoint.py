"""Crash-safe files: the umask is honoured, killed writers' temporaries are removable, and an
unreadable checkpoint names its file and the way out."""

from __future__ import annotations

import io
import os
import stat

import pytest
import torch

from torchdmp.checkpoint import (
    atomic_torch_save,
    atomic_write_json,
    remove_stale_temporaries,
    temporary_path,
    torch_load,
)
from torchdmp.exceptions import CheckpointError


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_files_honour_the_umask(tmp_path, umask: int) -> None:
    old = os.umask(umask)
    try:
        atomic_write_json(tmp_path / "results.json", {"a": 1})
        atomic_torch_save(tmp_path / "checkpoint.pt", {"x": torch.ones(2)})
    finally:
        os.umask(old)
    for name in ("results.json", "checkpoint.pt"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o666 & ~umask, (name, oct(mode))


def test_only_our_temporaries_are_removed(tmp_path) -> None:
    ours = [temporary_path(tmp_path / "checkpoint.pt"), temporary_path(tmp_path / "v.gif", ".gif")]
    sub = tmp_path / "sessions" / "a"
    sub.mkdir(parents=True)
    ours.append(temporary_path(sub / "checkpoint.pt"))
    others = [tmp_path / ".notes.tmp", tmp_path / "data.tmp", tmp_path / ".x.0123.tmp"]
    for p in ours + others:
        p.write_bytes(b"partial")
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted(ours[:2])
    assert ours[2].exists()
    assert remove_stale_temporaries(tmp_path, recursive=True) == [ours[2]]
    assert all(p.exists() for p in others)
    assert remove_stale_temporaries(tmp_path / "missing") == []


def test_a_failed_write_leaves_no_temporary(tmp_path, monkeypatch) -> None:
    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_json(tmp_path / "r.json", {})
    assert list(tmp_path.iterdir()) == []


def _truncated() -> bytes:
    buf = io.BytesIO()
    torch.save({"x": torch.ones(1000)}, buf)
    return buf.getvalue()[:300]


@pytest.mark.parametrize(
    ("data", "word"),
    [(b"", "empty"), (b"garbage" * 20, "Unpickling"), (_truncated(), "Error")],
    ids=["empty", "garbage", "truncated"],
)
def test_unreadable_checkpoints_name_the_file_and_the_way_out(tmp_path, data, word) -> None:
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(data)
    with pytest.raises(CheckpointError, match=word) as info:
        torch_load(path)
    assert str(path) in str(info.value) and "move" in str(info.value)
    with pytest.raises(CheckpointError, match="--restart"):
        torch_load(path, hint="run again with --restart")


def test_a_missing_checkpoint_is_still_file_not_found(tmp_path) -> None:
    with pytest.raises(FileNotFoundError):
        torch_load(tmp_path / "none.pt")
