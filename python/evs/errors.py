"""The evs exception hierarchy. The Rust core raises these through the bindings."""

from __future__ import annotations


class EvsError(Exception):
    """Base class of every error evs raises on purpose."""


class InvalidParameterError(EvsError, ValueError):
    """A parameter is outside its domain (non-finite, non-positive, not positive definite...)."""


class ShapeError(EvsError, ValueError):
    """An array has the wrong shape, dtype or layout."""


class OutOfDomainError(EvsError, ValueError):
    """The feature map or the control law is undefined here (the target behind the camera, or
    at the robot)."""


class CancelledError(EvsError):
    """A long computation was interrupted."""


class CheckpointError(EvsError):
    """A checkpoint directory is corrupt or belongs to another sweep."""


__all__ = [
    "CancelledError",
    "CheckpointError",
    "EvsError",
    "InvalidParameterError",
    "OutOfDomainError",
    "ShapeError",
]
