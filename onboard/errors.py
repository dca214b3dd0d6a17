"""Errors shared across the package."""


class UserError(Exception):
    """Bad input from the user (file, option, config): shown as one line, exit code 2, no traceback."""
