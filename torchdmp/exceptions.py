"""Exceptions raised by torchdmp.

Every error that torchdmp raises for bad input derives from :class:`TorchDMPError` and from
the matching built-in (``ValueError`` or ``RuntimeError``), so ``except ValueError`` keeps
working in user code. Messages name the offending argument and what was expected.
"""

from __future__ import annotations


class TorchDMPError(Exception):
    """Base class of all torchdmp errors."""


class InvalidArgumentError(TorchDMPError, ValueError):
    """An argument has the wrong value, shape, dtype or device."""


class NonFiniteError(TorchDMPError, ValueError):
    """A tensor that must be finite (parameters, costs, states) contains NaN or inf."""


class ExplorationError(TorchDMPError, RuntimeError):
    """PI² was used out of order, e.g. ``step`` without a pending exploration sample."""


class SimulationError(TorchDMPError, RuntimeError):
    """A physics roll-out diverged or could not be executed."""


class UnreachableError(TorchDMPError, ValueError):
    """A task-space target lies outside the robot's reachable workspace."""


class CheckpointError(TorchDMPError, RuntimeError):
    """A checkpoint cannot be read, or belongs to a run with other settings.

    The message names the file and the way out (start the session afresh or move the file
    aside).
    """


class TorchDMPWarning(UserWarning):
    """A setting that works but is probably not what was meant, or a step that was skipped."""


class InsufficientMemoryError(TorchDMPError, MemoryError):
    """A computation needs more memory than is available (e.g. a roll-out of a huge batch).

    The message says how much it needs and how to split the work.
    """
