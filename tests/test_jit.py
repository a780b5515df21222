"""torchdmp._jit: the kernels are optional, and TORCHDMP_JIT=0 turns them off."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def _probe(env: dict[str, str]) -> str:
    code = (
        "from torchdmp import _jit, _stepping\n"
        "from torchdmp.robot import _ik_kernel\n"
        "from torchdmp.tasks import avoidance\n"
        "print(_jit.AVAILABLE, _stepping._step_kernel is None, _ik_kernel.track is None,"
        " avoidance._field_kernel is None)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, **env}
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_disabled_by_the_environment_variable() -> None:
    pytest.importorskip("mujoco")
    assert _probe({"TORCHDMP_JIT": "0"}) == "False True True True"


def test_enabled_with_numba() -> None:
    pytest.importorskip("numba")
    pytest.importorskip("mujoco")
    assert _probe({"TORCHDMP_JIT": "1"}) == "True False False False"


def test_kernel_is_none_without_numba(monkeypatch) -> None:
    from torchdmp import _jit

    monkeypatch.setattr(_jit, "_NUMBA", None)

    @_jit.kernel()
    def f(x):  # pragma: no cover (never compiled)
        return x

    assert f is None
