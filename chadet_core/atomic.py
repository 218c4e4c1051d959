"""Atomic file writes: a crash or Ctrl-C never leaves half a file, and nothing is replaced
unless the caller says so. `atomic_write` for a file written in one call; `temporary_beside` +
`publish` for one written over time (a recording streamed by Rerun's file sink)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temporary_beside(path: Path, suffix: str = "") -> Path:
    """A new, empty, hidden file in `path`'s folder (created, so the name is this caller's),
    given the permissions a plain open() would (mkstemp makes 0600 files)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    return Path(tmp)


def publish(tmp: Path, path: Path, overwrite: bool = False) -> None:
    """Move the finished `tmp` onto `path`.

    Without `overwrite` it never replaces a file, even one that appeared at `path` while `tmp`
    was written: a hard link fails where a rename would not. That case raises FileExistsError
    and keeps `tmp`, so nothing written is lost.
    """
    if overwrite:
        os.replace(tmp, path)
        return
    appeared = f"{path} appeared while it was being written; the new file is kept as {tmp}"
    try:
        os.link(tmp, path)
    except FileExistsError as exc:
        raise FileExistsError(appeared) from exc
    except OSError as exc:
        # No hard links on this file system: check, then rename (a small race, no loss).
        if path.exists():
            raise FileExistsError(appeared) from exc
        os.rename(tmp, path)
        return
    tmp.unlink()


def atomic_write(path: str | Path, write: Callable[[str], object], overwrite: bool = False) -> None:
    """Call `write(tmp_path)` on a temporary file beside `path`, then publish it onto `path`.

    The temporary name keeps the suffix, for writers that pick the format by extension (cv2).
    Raises FileExistsError when `path` exists and not `overwrite`.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists (pass overwrite to replace it)")
    tmp = temporary_beside(path, path.suffix)
    try:
        write(str(tmp))
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    publish(tmp, path, overwrite)
