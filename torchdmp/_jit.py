"""Optional compiled kernels for the sequential CPU loops (numba).

Two loops of the pick-and-place task cannot be batched over time: the coupled DMP roll-out
(the avoidance field depends on the state) and the differential IK (each step starts from
the last). In numpy each step is dozens of small array operations whose cost is mostly
dispatch; compiled, a step is a few hundred floating-point operations. numba
(https://numba.pydata.org) compiles them when it is installed (the ``sim`` extra installs it);
without it, or with ``TORCHDMP_JIT=0`` in the environment, the numpy implementations run.
Compiled kernels are cached on disk (numba's ``cache=True``: in ``__pycache__`` beside the
sources, or numba's user-wide cache directory where that is read-only), so only the first
process on a machine pays the compilation (about 5 s for all kernels); without any writable
cache directory every process compiles them.

Each kernel is tested against its numpy implementation; where a kernel promises the same
numbers bit for bit, its docstring says so and its test checks equality.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: environment variable: "0" disables the compiled kernels (numpy runs instead)
ENV = "TORCHDMP_JIT"


def _numba() -> Any:
    if os.environ.get(ENV, "1").strip() == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


_NUMBA = _numba()
#: whether compiled kernels are in use in this process
AVAILABLE = _NUMBA is not None


def kernel(fastmath: bool | set[str] = False) -> Callable[[F], F | None]:
    """Decorator: the function compiled by ``numba.njit(cache=True, nogil=True)``, or None
    when numba is not in use (the caller then runs its numpy implementation).

    Args:
        fastmath: numba's ``fastmath`` flags; ``{"contract"}`` alone lets a·b + c become one
            fused multiply-add (as torch's vectorised reductions compute sums of squares),
            and allows no other reordering.
    """

    def wrap(fn: F) -> F | None:
        if _NUMBA is None:
            return None
        try:
            return _NUMBA.njit(cache=True, nogil=True, fastmath=fastmath)(fn)
        except RuntimeError:  # no writable cache directory: compile in every process instead
            return _NUMBA.njit(cache=False, nogil=True, fastmath=fastmath)(fn)

    return wrap
