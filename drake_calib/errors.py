"""The one exception type for bad user input (files, set-ups, command-line values).

Its message names the file and, where there is one, the row and column, so the command line can
print it as a single line and exit non-zero.
"""


class InputError(ValueError):
    """Bad user input; the message says where (file, row, column) and what was expected."""


class CalibrationError(RuntimeError):
    """An identification that cannot give a trustworthy answer (rank collapse, non-finite values)."""
