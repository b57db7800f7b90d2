"""One error type for everything a user can get wrong (bad file, bad field, impossible option).

The CLIs catch :class:`InputError`, print its one-line message and exit with status 2.
"""
from __future__ import annotations

import os


class InputError(Exception):
    """A user-caused error. ``str(err)`` is one line: ``<file>: <field>: <message>``."""

    def __init__(self, path: str | os.PathLike | None, field: str | None, message: str):
        self.path = None if path is None else os.fspath(path)
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __reduce__(self):  # pickle with the three fields (errors travel back from worker processes)
        return (type(self), (self.path, self.field, self.message))

    def __str__(self) -> str:  # one line, always
        parts = [p for p in (self.path, self.field) if p]
        text = ": ".join(parts + [self.message])
        return " ".join(text.split())
