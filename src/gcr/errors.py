"""One exception type for every user-facing error, so the CLI can print it without a traceback."""


class GcrError(Exception):
    """A problem the user can fix; the message names the problem and the fix."""
