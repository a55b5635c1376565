"""Atomic file output.

Every file orcaform writes goes through these helpers: the data is written to a temporary file
in the destination folder and then moved over the destination with :func:`os.replace`, which is
atomic on POSIX and Windows.  A reader (or a sweep worker that is killed half-way) therefore
sees either the old file or the complete new one, never a truncated file.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_save_npz",
    "atomic_savefig",
    "atomic_write_bytes",
    "atomic_write_text",
]

# mkstemp creates files readable by the owner only; outputs get the usual permissions instead.
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success move it over ``path`` atomically.

    For writers that insist on a file name of their own (e.g. matplotlib's animation
    writers).  The parent folders are created; on any error, including KeyboardInterrupt, the
    temporary file is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : path-like
        Destination file.
    suffix : str
        Suffix of the temporary file (some writers choose the format from it).
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix, dir=dest.parent)
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        yield Path(tmp)
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; create the parent folders if needed.

    Parameters
    ----------
    path : path-like
        Destination file.
    data : bytes
        The complete file content.

    Returns
    -------
    pathlib.Path
        The destination path.
    """
    dest = Path(path)
    with atomic_path(dest) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return dest


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_save_npz(path: str | os.PathLike[str], **arrays: Any) -> Path:
    """Save ``arrays`` as an uncompressed ``.npz`` archive, atomically.

    The archive is built in memory, so the same arrays always give the same bytes (numpy's
    zip writer stores a fixed timestamp), which makes bit-identical reruns checkable with a
    file hash.
    """
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_savefig(fig: Any, path: str | os.PathLike[str], **kw: Any) -> Path:
    """Save a matplotlib figure atomically; ``kw`` goes to ``Figure.savefig``.

    The format is taken from ``kw["format"]`` or else from the file suffix.
    """
    dest = Path(path)
    fmt = kw.pop("format", None) or (dest.suffix[1:] or "png")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **kw)
    return atomic_write_bytes(dest, buf.getvalue())
