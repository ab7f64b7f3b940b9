"""The one error every automaton reader raises: which file, which line, what is wrong."""

from __future__ import annotations


class ReadError(ValueError):
    """A file that does not hold a valid automaton in the expected format."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None):
        self.message = message
        self.file = file
        self.line = line
        where = ""
        if file is not None:
            where = str(file) + (f", line {line}" if line is not None else "") + ": "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(where + message)
