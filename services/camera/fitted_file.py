"""The camera's fitted JSON files (covariance, ground check, openings check): one way to
write and read them, so a missing or malformed file is one clear line whatever its kind."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from forksight.errors import InputError

# what a caller's validation may raise on a malformed file
MALFORMED = (ValueError, KeyError, TypeError, AttributeError, IndexError)


def write(data: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


@contextmanager
def read(path: str | Path, fmt: str, what: str) -> Iterator[dict[str, Any]]:
    """The parsed file, once it exists and carries ``"format": fmt``; a MALFORMED error the
    caller raises while checking it inside the ``with`` becomes ``{path}: not a camera
    {what} file (…)``."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such camera {what} file")
    try:
        m = json.loads(p.read_text())
        got = m.get("format") if isinstance(m, dict) else None
        if got != fmt:
            raise ValueError(f"format {got!r}, expected {fmt!r}")
        yield m
    except MALFORMED as exc:
        raise InputError(f"{p}: not a camera {what} file ({exc})") from exc
