"""The exception type for user mistakes: the CLI prints its message as one line, no traceback."""


class UserError(Exception):
    """Bad input from a user (a file, an option, a submission); the message says what to do."""
