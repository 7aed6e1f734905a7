"""Input files read safely: a regular file, a size limit, UTF-8 text, bounded nesting.

Every file a user hands to tiltcas (a vehicle file, a printed-conditions file, a
reference CSV, a 4-D atlas manifest) is read through :func:`read_text`, so a FIFO does
not hang, ``/dev/zero`` or a huge file is refused before it is read whole, and a binary
or non-UTF-8 file is a :class:`tiltcas.errors.ParameterError` naming the file, not a
traceback. :func:`parse_json` and :func:`parse_toml` add the parse and nesting checks.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

from tiltcas.errors import ParameterError

__all__ = ["MAX_INPUT_BYTES", "MAX_NESTING", "read_text", "parse_json", "parse_toml", "check_nesting"]

#: Largest input file read whole, bytes (1 MiB): a vehicle file or a manifest is a few kB.
MAX_INPUT_BYTES: int = 2**20
#: Deepest nesting of tables or arrays accepted in a JSON or TOML input.
MAX_NESTING: int = 16


def read_text(path: str | Path, what: str, limit: int = MAX_INPUT_BYTES, kind: str = "") -> str:
    """The text of a regular UTF-8 file of at most ``limit`` bytes.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for the message (e.g. ``"vehicle"``).
    limit : int
        Largest size, bytes.
    kind : str
        The format, for the message (``"JSON"``: "expected a readable JSON file").

    Raises
    ------
    ParameterError
        Naming ``what`` and the file: missing or unreadable, not a regular file (a FIFO,
        a device, a folder), larger than ``limit``, holding NUL bytes (binary), or not UTF-8.
    """
    name = str(path)
    try:
        # O_NONBLOCK: opening a FIFO without a writer returns at once instead of hanging.
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ParameterError(what, name, f"a readable {kind + ' ' if kind else ''}file ({reason})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ParameterError(what, name, "a regular file (not a FIFO, device or folder)")
        if st.st_size > limit:
            raise ParameterError(what, name, f"a file of at most {limit} bytes (it has {st.st_size})")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ParameterError(what, name, f"a readable file ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while being read
        raise ParameterError(what, name, f"a file of at most {limit} bytes")
    nul = data.find(b"\0")
    if nul >= 0:
        raise ParameterError(what, name, f"a text file (NUL byte at offset {nul}: binary)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(what, name, f"a UTF-8 text file (invalid byte at offset {exc.start})") from None


def check_nesting(data: object, what: str, max_depth: int = MAX_NESTING) -> object:
    """``data`` if its dicts and lists nest at most ``max_depth`` deep, else a :class:`ParameterError`."""
    stack = [(data, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = list(item.values())
        elif isinstance(item, list):
            children = item
        else:
            continue
        if depth > max_depth:
            raise ParameterError(what, f"nesting deeper than {max_depth}", f"at most {max_depth} levels")
        stack.extend((c, depth + 1) for c in children)
    return data


def parse_json(text: str, what: str, name: str) -> object:
    """JSON ``text`` of file ``name`` parsed, nesting checked, or a :class:`ParameterError`."""
    try:
        data = json.loads(text)
    except RecursionError:
        raise ParameterError(what, name, f"JSON nested at most {MAX_NESTING} levels") from None
    except ValueError as exc:
        raise ParameterError(what, name, f"valid JSON ({exc})") from None
    return check_nesting(data, f"{what} {name}")


def parse_toml(text: str, what: str, name: str) -> object:
    """TOML ``text`` of file ``name`` parsed, nesting checked, or a :class:`ParameterError`."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ParameterError(what, name, f"TOML nested at most {MAX_NESTING} levels") from None
    except ValueError as exc:
        raise ParameterError(what, name, f"valid TOML ({exc})") from None
    return check_nesting(data, f"{what} {name}")
