"""Errors raised by the imaging stage.

Every message is one line that names the problem and, where there is one, the fix;
the command line prints it without a traceback and exits with code 2.
"""


class ImagingError(ValueError):
    """Bad imaging input: unreadable photo, no rods, a scale no rod matches, ..."""
