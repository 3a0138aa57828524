"""Named exceptions of the lqigdg pipeline; the CLI maps each to an exit status."""

__all__ = [
    "DesignError",
    "FirmwareLostError",
    "InfeasibleDesignError",
    "LqigdgError",
    "PredictedFailureError",
    "SpecError",
]


class LqigdgError(Exception):
    """Base class of every error the tool reports to its user."""


class SpecError(LqigdgError):
    """A rig spec that is missing, malformed or physically impossible.

    Parameters
    ----------
    path : str
        The spec file.
    key : str
        Dotted TOML key that is wrong, e.g. ``control.roll.R``.
    reason : str
        What is wrong with it.
    """

    def __init__(self, path, key, reason):
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key}: {reason}")


class DesignError(LqigdgError):
    """A design problem that is posed wrongly (e.g. not stabilisable)."""


class PredictedFailureError(DesignError):
    """With ``--strict``: the design's loop that flies is predicted to miss a scenario's criterion."""


class InfeasibleDesignError(DesignError):
    """The game has no stabilising saddle point; no gains may be emitted.

    Parameters
    ----------
    channel : str
        ``roll``, ``pitch`` or ``yaw``.
    failed : list of str
        Names of the failed checks.
    message : str
        Full human-readable explanation including the nearest feasible choices.
    """

    def __init__(self, channel, failed, message):
        self.channel = channel
        self.failed = list(failed)
        super().__init__(message)


class FirmwareLostError(LqigdgError):
    """The firmware under test died or stopped answering during a flight (its own exit status)."""
