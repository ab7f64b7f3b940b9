"""Line numbers of the keys and array elements of a TOML document.

`tomllib` parses TOML but forgets where each value was written.  A model file's errors
must point at a line, so this scanner walks the (already valid) TOML text once and
records the line of every key path it meets: ``machines[1].transitions[3]`` ->
line 52.  It understands what TOML allows (tables, arrays of tables, dotted keys, inline
tables, nested arrays, all four string kinds, comments); it is only ever used on text
that `tomllib` accepted, so it does not validate.
"""

from __future__ import annotations

Path = tuple  # a key path: str keys and int array indices


def key_lines(text: str) -> dict[Path, int]:
    """Map every key path of the document to the 1-based line where it starts."""
    return _Scanner(text).scan()


def line_of(lines: dict[Path, int], path: Path) -> int | None:
    """The line of `path`, or of its nearest recorded ancestor."""
    path = tuple(path)
    while path:
        if path in lines:
            return lines[path]
        path = path[:-1]
    return None


def format_path(path: Path) -> str:
    """``('machines', 0, 'events', 2)`` -> ``machines[0].events[2]``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_BARE = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")


class _Scanner:
    def __init__(self, text: str):
        self.s = text
        self.i = 0
        self.line = 1
        self.lines: dict[Path, int] = {}
        self.aot_count: dict[Path, int] = {}  # array-of-tables path -> number seen

    # -- low level -------------------------------------------------------------------
    def peek(self, k: int = 0) -> str:
        j = self.i + k
        return self.s[j] if j < len(self.s) else ""

    def advance(self, n: int = 1) -> None:
        for _ in range(n):
            if self.i < len(self.s):
                if self.s[self.i] == "\n":
                    self.line += 1
                self.i += 1

    def skip_ws(self, newlines: bool = False) -> None:
        while self.i < len(self.s):
            c = self.s[self.i]
            if c in " \t\r" or (newlines and c == "\n"):
                self.advance()
            elif c == "#":
                while self.i < len(self.s) and self.s[self.i] != "\n":
                    self.advance()
            else:
                return

    def record(self, path: Path) -> None:
        self.lines.setdefault(path, self.line)

    # -- document --------------------------------------------------------------------
    def scan(self) -> dict[Path, int]:
        table: Path = ()
        while True:
            self.skip_ws(newlines=True)
            if self.i >= len(self.s):
                return self.lines
            if self.peek() == "[":
                table = self.header()
            else:
                self.keyval(table)

    def header(self) -> Path:
        double = self.peek(1) == "["
        self.advance(2 if double else 1)
        self.skip_ws()
        keys = self.key()
        self.skip_ws()
        self.advance(2 if double else 1)
        path: Path = tuple(keys)
        if double:
            n = self.aot_count.get(path, 0)
            self.aot_count[path] = n + 1
            self.record(path)
            path = path + (n,)
        self.record(path)
        return path

    def keyval(self, table: Path) -> None:
        keys = self.key()
        path = table + tuple(keys)
        self.record(path)
        self.skip_ws()
        if self.peek() == "=":
            self.advance()
        self.skip_ws()
        self.value(path)

    def key(self) -> list[str]:
        parts = [self.simple_key()]
        while True:
            self.skip_ws()
            if self.peek() != ".":
                return parts
            self.advance()
            self.skip_ws()
            parts.append(self.simple_key())

    def simple_key(self) -> str:
        c = self.peek()
        if c in "\"'":
            return self.string()
        start = self.i
        while self.peek() and self.peek() in _BARE:
            self.advance()
        return self.s[start:self.i]

    # -- values ----------------------------------------------------------------------
    def value(self, path: Path) -> None:
        c = self.peek()
        if c == "[":
            self.array(path)
        elif c == "{":
            self.inline_table(path)
        elif c in "\"'":
            self.string()
        else:
            while self.peek() and self.peek() not in ",]}\n#":
                self.advance()

    def array(self, path: Path) -> None:
        self.advance()  # [
        index = 0
        while True:
            self.skip_ws(newlines=True)
            if self.peek() in ("]", ""):
                self.advance()
                return
            self.record(path + (index,))
            self.value(path + (index,))
            index += 1
            self.skip_ws(newlines=True)
            if self.peek() == ",":
                self.advance()

    def inline_table(self, path: Path) -> None:
        self.advance()  # {
        while True:
            self.skip_ws(newlines=True)
            if self.peek() in ("}", ""):
                self.advance()
                return
            keys = self.key()
            sub = path + tuple(keys)
            self.record(sub)
            self.skip_ws()
            if self.peek() == "=":
                self.advance()
            self.skip_ws()
            self.value(sub)
            self.skip_ws(newlines=True)
            if self.peek() == ",":
                self.advance()

    def string(self) -> str:
        q = self.peek()
        triple = self.s.startswith(q * 3, self.i)
        self.advance(3 if triple else 1)
        start = self.i
        while self.i < len(self.s):
            if q == '"' and self.peek() == "\\":
                self.advance(2)
                continue
            if triple and self.s.startswith(q * 3, self.i):
                # a closing delimiter may be followed by up to two more quotes
                while self.s.startswith(q * 4, self.i):
                    self.advance()
                end = self.i
                self.advance(3)
                return self.s[start:end]
            if not triple and self.peek() == q:
                end = self.i
                self.advance()
                return self.s[start:end]
            self.advance()
        return self.s[start:]
