"""Exceptions that mean "the user asked for something wrong"; the CLI prints them as one line."""


class GranchaosError(Exception):
    """Base class of every error caused by user input or by a run that cannot go on."""


class ConfigError(GranchaosError, ValueError):
    """An invalid parameter; the message names the field."""


class SimulationError(GranchaosError, RuntimeError):
    """A run that blew up (NaN or overlap beyond the limit); the message names the step and disk."""
