"""Reading TOML input files with one clear error per problem.

`load_toml` turns an unreadable, empty, binary or malformed file into an `InputError`
(with the TOML line). `Table` wraps one table of the document with its dotted path, so
that each accessor names the exact field that is missing, misspelt, of the wrong type,
not finite or out of range; `Table.done()` refuses keys nobody asked for and suggests the
close one ("did you mean ...").
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path

from verify.errors import InputError


def load_toml(path: Path) -> dict:
    """Parse a TOML file; every way it can be unreadable is an InputError."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file", "not found")
    if not path.is_file():
        raise InputError(path, "file", "not a regular file")
    raw = path.read_bytes()
    if not raw.strip():
        raise InputError(path, "file", "is empty")
    if b"\x00" in raw:
        raise InputError(path, "file", "is binary, not a TOML text file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(path, "file", f"is not UTF-8 text (byte {e.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            what = msg[: m.start()].strip().rstrip(".").lower()
            raise InputError(
                path, f"line {m.group(1)}", f"TOML syntax error: {what} (column {m.group(2)})"
            ) from None
        raise InputError(path, "file", f"TOML syntax error: {msg}") from None


def _kind(value) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


class Table:
    """One TOML table and its dotted path in the file."""

    def __init__(self, data: dict, file: Path, path: str = ""):
        if not isinstance(data, dict):
            raise InputError(file, path or "file", f"expected a table, got {_kind(data)}")
        self.data, self.file, self.path = data, file, path
        self.used: set[str] = set()

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, message: str) -> InputError:
        return InputError(self.file, self.field(key), message)

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key, default, required):
        self.used.add(key)
        if key not in self.data:
            if required:
                # a missing key is most often a misspelt one: name the one that is there
                close = difflib.get_close_matches(key, [k for k in self.data if k not in self.used])
                if close:
                    raise self.error(close[0], f"unknown key; did you mean {key!r}?")
                raise self.error(key, "missing")
            return default, False
        return self.data[key], True

    def number(self, key, default=None, required=False, min=None, min_open=False, max=None):
        value, present = self._get(key, default, required)
        if not present:
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {_kind(value)}")
        return self._check_number(key, float(value), min, min_open, max)

    def _check_number(self, key, x, lo, lo_open, hi):
        if not math.isfinite(x):
            raise self.error(key, f"must be a finite number, got {x}")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise self.error(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {x:g}")
        if hi is not None and x > hi:
            raise self.error(key, f"must be <= {hi:g}, got {x:g}")
        return x

    def integer(self, key, default=None, required=False, min=None, max=None):
        value, present = self._get(key, default, required)
        if not present:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {_kind(value)}")
        if (min is not None and value < min) or (max is not None and value > max):
            raise self.error(key, f"must be in [{min}, {max}], got {value}")
        return value

    def string(self, key, default=None, required=False, choices=None):
        value, present = self._get(key, default, required)
        if not present:
            return value
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {_kind(value)}")
        if choices is not None and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error(key, f"must be one of {', '.join(map(repr, choices))}{hint}")
        return value

    def numbers(self, key, default=None, required=False, length=None, min_length=None, inf=False):
        """An array of finite numbers (with ``inf``, +inf allowed too)."""
        value, present = self._get(key, default, required)
        if not present:
            return value
        return self._finite_list(key, value, length, min_length, inf)

    def _finite_list(self, key, value, length=None, min_length=None, inf=False):
        if not isinstance(value, list):
            raise self.error(key, f"expected an array of numbers, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise self.error(key, f"expected {length} numbers, got {len(value)}")
        if min_length is not None and len(value) < min_length:
            raise self.error(key, f"needs at least {min_length} values, got {len(value)}")
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.error(f"{key}[{i}]", f"expected a number, got {_kind(v)}")
            if not (math.isfinite(v) or (inf and v == math.inf)):
                what = "a finite number or inf" if inf else "a finite number"
                raise self.error(f"{key}[{i}]", f"must be {what}, got {v}")
        return [float(v) for v in value]

    def point(self, key, required=False):
        """An [x, y] or [lon, lat] pair."""
        return self.numbers(key, required=required, length=2)

    def points(self, key, required=False, min_length=3):
        """An array of [x, y] pairs."""
        value, present = self._get(key, None, required)
        if not present:
            return value
        if not isinstance(value, list) or len(value) < min_length:
            raise self.error(key, f"expected an array of at least {min_length} [x, y] points")
        return [tuple(self._finite_list(f"{key}[{i}]", p, 2)) for i, p in enumerate(value)]

    def table(self, key, required=False) -> Table:
        value, present = self._get(key, {}, required)
        return Table(value, self.file, self.field(key))

    def tables(self, key, required=False, min_length=1) -> list[Table]:
        """An array of tables (``[[key]]``)."""
        value, present = self._get(key, [], required)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, f"expected an array of tables ([[{key}]]), got {_kind(value)}")
        if present and len(value) < min_length:
            raise self.error(key, f"needs at least {min_length} entries")
        return [Table(v, self.file, f"{self.field(key)}[{i}]") for i, v in enumerate(value)]

    def done(self) -> None:
        """Refuse keys nobody asked for, suggesting the nearest known one."""
        for key in self.data:
            if key not in self.used:
                close = difflib.get_close_matches(key, sorted(self.used), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise self.error(key, f"unknown key{hint}")
