"""The one exception type whose message is meant for a person.

Operators turn a :class:`MocapError` into ``self.report({'ERROR'}, str(err))`` and
``{'CANCELLED'}``; the CLI prints it as one line on stderr and exits with code 2.
Anything else escaping is a bug (exit code 1, traceback).
"""


class MocapError(Exception):
    """Bad or insufficient input, described so that the user can act on it.

    Parameters
    ----------
    message : str
        What is wrong and where, e.g. ``"view cam3 has 3 landmarks; calibration needs at least 6"``.
    where : str, optional
        A short locator (file, key, view, landmark) kept separately for reports.
    """

    def __init__(self, message, where=None):
        super().__init__(message)
        self.where = where


class MocapWarning(UserWarning):
    """A non-fatal problem worth showing the user (poorly determined focal length...)."""
