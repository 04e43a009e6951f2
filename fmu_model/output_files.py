"""The one way granbeam writes a file: a temporary beside the target, then an atomic rename.

Why: a reader of the target sees the old file or the whole new one, never a half-written
one; a crash leaves the old file; and a symbolic link planted at the target is replaced,
not followed (``rename`` acts on the directory entry), so no file outside the folder is
written through it. The temporary is created with ``O_CREAT | O_EXCL | O_NOFOLLOW``:
it cannot be a file or link that was there before. Standard library only (the bottom
package, imported by every command).
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO

_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def _temporary_name(path: Path) -> Path:
    """``.NAME.<random>.part<suffix>`` beside ``path`` (the suffix kept: writers infer the format)."""
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.part{path.suffix}")


@contextlib.contextmanager
def temporary_path(path: str | Path, mode: int = 0o666) -> Iterator[Path]:
    """A new empty file beside ``path`` for a writer that wants a path (matplotlib, zip, numpy);
    renamed over ``path`` when the block ends normally, removed when it raises."""
    path = Path(path)
    temporary = _temporary_name(path)
    os.close(os.open(temporary, _FLAGS, mode))
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)


@contextlib.contextmanager
def replacing(path: str | Path, mode: str = "w", *, encoding: str | None = "utf-8",
              newline: str | None = None, permissions: int = 0o666) -> Iterator[IO]:
    """An open file object whose content replaces ``path`` atomically when the block ends."""
    path = Path(path)
    temporary = _temporary_name(path)
    fd = os.open(temporary, _FLAGS, permissions)
    try:
        binary = "b" in mode
        with os.fdopen(fd, "wb" if binary else "w", encoding=None if binary else encoding,
                       newline=None if binary else newline) as handle:
            fd = -1
            yield handle
        os.replace(temporary, path)
    finally:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """``text`` into ``path`` through a temporary and a rename."""
    with replacing(path, "w", encoding=encoding) as handle:
        handle.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """``data`` into ``path`` through a temporary and a rename."""
    with replacing(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def same_file(a: str | Path, b: str | Path) -> bool:
    """``a`` and ``b`` are one file (the same path, a hard link or a symbolic link to it); False
    when either cannot be found or read."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
