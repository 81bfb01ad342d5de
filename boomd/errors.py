"""One exception type for bad input, so the CLI can print it and exit non-zero."""


class BoomdError(Exception):
    """Bad input from a user: a file, a key, a hole, a joint value. The message names it."""


class ValidationError(BoomdError):
    """A file or value failed validation; `path` names where (file and key path)."""

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)
