"""The evs exception hierarchy. The Rust core raises these through the bindings."""

from __future__ import annotations

from typing import Any


class EvsError(Exception):
    """Base class of every error evs raises on purpose."""


class InvalidParameterError(EvsError, ValueError):
    """A parameter is outside its domain (non-finite, non-positive, not positive definite...)."""


class ShapeError(EvsError, ValueError):
    """An array has the wrong shape, dtype or layout."""


class OutOfDomainError(EvsError, ValueError):
    """The feature map or the control law is undefined here (the target behind the camera, or
    at the robot)."""


class MissingDependencyError(EvsError, ImportError):
    """An optional tool or package that a call needs is not installed (pandas for
    ``to_pandas``, ffmpeg for an .mp4 animation); the message names it and how to get it."""


class CancelledError(EvsError):
    """A long computation was interrupted."""


class CheckpointError(EvsError):
    """A checkpoint directory is corrupt, in use or belongs to another sweep, or a result file
    is damaged."""


class CheckpointIOError(CheckpointError, OSError):
    """A checkpoint or result file could not be written or read: the `CheckpointError` names
    the path; ``errno``, ``strerror`` and ``filename`` are the operating system's."""

    def __init__(self, message: str, errno: int | None, strerror: str | None, filename: Any):
        OSError.__init__(self, errno, strerror, filename)
        self.message = message

    def __str__(self) -> str:
        return self.message

    def __reduce__(self) -> Any:
        return (type(self), (self.message, self.errno, self.strerror, self.filename))


__all__ = [
    "CancelledError",
    "CheckpointError",
    "CheckpointIOError",
    "EvsError",
    "InvalidParameterError",
    "MissingDependencyError",
    "OutOfDomainError",
    "ShapeError",
]
