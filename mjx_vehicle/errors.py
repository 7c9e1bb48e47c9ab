"""Errors that the command line turns into one line on stderr and exit code 2."""


class UsageError(ValueError):
    """Bad usage or bad input: a config key, a name, a file. The message is one line for the user."""
