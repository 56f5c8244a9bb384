"""The one exception type the CLI reports as a one-line reason.

Raise `InputError` for anything the user can fix (a bad file, a missing column,
an impossible parameter). The CLI prints its message on one line and exits
non-zero; a traceback appears only with --debug. Anything else is a bug.
"""


class InputError(Exception):
    """Bad input: the message names the file or value and the problem."""


class ArtifactError(InputError):
    """An artifact folder is missing, incomplete or fails verification."""
