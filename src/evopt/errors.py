"""Error types. Every input check raises [`InputError`][evopt.vehicles.drivetrain.InputError] with a message that
names the field,
column, row or vehicle at fault and, where it can, says how to fix it."""

from __future__ import annotations


class EvoptError(Exception):
    """Base class of evopt's errors."""


class InputError(EvoptError, ValueError):
    """Bad user input (a vehicle, trip, table or scenario); the message names the culprit."""


class SolverError(EvoptError, RuntimeError):
    """A numerical solve failed on every solver tried."""
