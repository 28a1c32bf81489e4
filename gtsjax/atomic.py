"""Atomic file writes: a file is either the old one or the complete new one, never half written.

Every writer of a file that a user may rely on (checkpoints, policies, track CSVs, the racing-line
cache, run metadata, replay pages) goes through `atomic_path`: write a temporary file in the same
folder (so `os.replace` is a rename on one filesystem), then replace the destination. A crash or an
exception while writing leaves the destination untouched and removes the temporary file.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path, *, durable: bool = False):
    """Yields a temporary path next to `path`; on a normal exit it replaces `path`.

    durable: also fsync the file before the rename and the folder after it, so the new file
    survives a power loss, not only a killed process (checkpoints need that; caches do not).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Not tempfile.mkstemp: its files are mode 0600, and a replaced file should get the usual
    # permissions (0666 less the umask), like one written in place.
    while True:
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            break
        except FileExistsError:
            continue
    try:
        yield tmp
        if durable:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if durable:
        with contextlib.suppress(OSError):  # some filesystems cannot fsync a directory
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)


def write_text(path, text: str, *, durable: bool = False) -> None:
    """Write `text` (UTF-8) to `path` atomically (`durable`: as `atomic_path`'s)."""
    with atomic_path(path, durable=durable) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
