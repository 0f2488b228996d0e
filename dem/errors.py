"""Errors raised by the DEM engine.

Every message is one line that names the problem and, where there is one, the fix;
the command line prints it without a traceback and exits with code 2.
"""


class DEMError(ValueError):
    """Bad DEM input or a run that cannot go on (bad parameter, empty model, ...)."""


class UnstableTimeStepError(DEMError):
    """A requested time step above the stable limit of the contact model."""


class BlowUpError(DEMError):
    """A run whose state became non-finite or absurdly fast; the state is saved."""
