"""One exception type for bad input, so the CLI can print it and exit non-zero."""

import re

# A key path written onto its file name (`plan.yaml.holes[3].id`, as the validators join them):
# the file ends at the last known file extension followed by a key or an index.
_FILE_THEN_KEY = re.compile(r"^(.*\.(?:ya?ml|json|npz|dbc|mcap))[.\[](.+)$")


def key_path(path: str) -> str:
    """`plan.yaml.holes[3].id` → `plan.yaml: holes[3].id`, so that the key does not read as part
    of the file name; anything else unchanged."""
    m = _FILE_THEN_KEY.match(path)
    if m is None:
        return path
    rest = path[len(m.group(1)):]
    return f"{m.group(1)}: {rest[1:] if rest[0] == '.' else rest}"


class BoomdError(Exception):
    """Bad input from a user: a file, a key, a hole, a joint value. The message names it."""


class ValidationError(BoomdError):
    """A file or value failed validation; `path` names where (file and key path)."""

    def __init__(self, path: str, message: str):
        self.path = key_path(path) if path else path
        super().__init__(f"{self.path}: {message}" if self.path else message)
