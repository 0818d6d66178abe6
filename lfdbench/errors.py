"""Errors raised by lfdbench.

Every error a user can cause derives from :class:`LfdBenchError`; the command
line prints its message without a traceback and exits with its ``exit_code``.
"""

from __future__ import annotations


class LfdBenchError(Exception):
    """Base class of all errors that carry a message meant for the user."""

    exit_code = 1


class InvalidDemonstrationError(LfdBenchError, ValueError):
    """A demonstration (times, states, velocities) is malformed."""

    exit_code = 3


class ConfigError(LfdBenchError, ValueError):
    """A configuration value is unknown or of the wrong type."""

    exit_code = 2


class UnknownPluginError(ConfigError, KeyError):
    """No method or task of that name is registered."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class ContractError(LfdBenchError):
    """A method or task plugin breaks the lfdbench plugin contract."""

    exit_code = 4


class FitFailed(LfdBenchError):
    """A method could not produce a model it can vouch for.

    Parameters
    ----------
    status : str
        A short machine-readable status, e.g. ``"infeasible"`` or
        ``"solver_inaccurate"``; it becomes the run record's ``failure_kind``.
    message : str
        What went wrong, for people.
    info : dict, optional
        Diagnostics (solver status, iterations, ...) kept in the run record.
    """

    exit_code = 5

    def __init__(self, status: str, message: str, info: dict | None = None):
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message
        self.info = dict(info or {})


class OutputError(LfdBenchError, OSError):
    """An output folder cannot be written (permissions, full disk, ...)."""

    exit_code = 6


class UnfinishedJobsError(LfdBenchError):
    """Jobs of a sweep ended without a result and left no record (under SLURM: cancelled while
    pending, killed for memory, a node failure); a rerun of the same command redoes them."""

    exit_code = 7
