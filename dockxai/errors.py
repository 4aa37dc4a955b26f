"""The one exception type that the CLI turns into a single line on stderr."""


class DockxaiError(Exception):
    """A problem the user can fix: the message names the problem and the fix."""
