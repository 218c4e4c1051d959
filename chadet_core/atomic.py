"""Atomic file writes: a crash or Ctrl-C never leaves half a file, nothing is replaced unless the
caller says so, and a write that fails is an `OSError` naming the file and the cause.

`atomic_write` for a file written in one call; `temporary_beside` + `publish` for one written
over time (a recording streamed by Rerun's file sink).
"""
from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path
from typing import Callable

#: Less free space than this after a failed write means the disk was full.
_FULL_DISK_BYTES = 1 << 20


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


def free_name(path: Path) -> Path:
    """`path`, or the first of `stem-2.ext`, `stem-3.ext`, ... that does not exist."""
    candidate, number = path, 2
    while candidate.exists():
        candidate = path.with_name(f"{path.stem}-{number}{path.suffix}")
        number += 1
    return candidate


def publish(tmp: Path, path: Path, overwrite: bool = False) -> None:
    """Move the finished `tmp` onto `path`.

    Without `overwrite` it never replaces a file, even one that appeared at `path` while `tmp`
    was written (another run saving to the same name): a hard link fails where a rename would
    not. Then `tmp` is kept under a free visible name beside `path` (`stem-2.ext`, ...) and
    FileExistsError says where, so nothing written is lost.
    """
    if overwrite:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError as exc:
        raise FileExistsError(_keep_visible(tmp, path)) from exc
    except OSError as exc:
        # No hard links on this file system: check, then rename (a small race, no loss).
        if path.exists():
            raise FileExistsError(_keep_visible(tmp, path)) from exc
        os.rename(tmp, path)
        return
    tmp.unlink()


def _keep_visible(tmp: Path, path: Path) -> str:
    """Move `tmp` to the first free `stem-N.ext` beside `path` and say so."""
    while True:
        kept = free_name(path)
        try:
            os.link(tmp, kept)
            tmp.unlink()
            break
        except FileExistsError:
            continue            # taken between the check and the link: try the next name
        except OSError:
            os.rename(tmp, kept)
            break
    return f"{path} appeared while this run wrote it (another run?); this run's file is kept as {kept}"


def write_failure(written: Path) -> OSError | None:
    """Why a write to `written` stopped short, when the file system says so: the process's file-size
    limit (`ulimit -f`; EFBIG) reached by the file, or no space left on its disk (ENOSPC).

    For writers that report a failed write as a return value or their own exception type (cv2,
    open3d, torch.save, Rerun's file sink), so that the user sees the cause and not a bug.
    """
    import resource     # only on this failure path: the inference-only import stays light

    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    try:
        size = written.stat().st_size
    except OSError:
        size = 0
    if limit != resource.RLIM_INFINITY and size >= limit:
        return OSError(errno.EFBIG, f"{os.strerror(errno.EFBIG)} (the file-size limit, ulimit -f, is {limit} bytes)",
                       str(written))
    try:
        disk = os.statvfs(written.parent)
    except OSError:
        return None
    free = disk.f_frsize * (disk.f_bfree if os.geteuid() == 0 else disk.f_bavail)
    if free < _FULL_DISK_BYTES:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(written))
    return None


def atomic_write(path: str | Path, write: Callable[[str], object], overwrite: bool = False) -> None:
    """Call `write(tmp_path)` on a temporary file beside `path`, then publish it onto `path`.

    The temporary name keeps the suffix, for writers that pick the format by extension (cv2).
    Raises FileExistsError when `path` exists and not `overwrite`. A failed write raises an
    OSError naming `path` and the cause (its errno: ENOSPC, EFBIG, EACCES, EROFS, ...), whatever
    the writer raised; the temporary file is removed and what was at `path` stays.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists (pass overwrite to replace it)")
    tmp = temporary_beside(path, path.suffix)
    try:
        write(str(tmp))
    except BaseException as exc:
        cause = write_failure(tmp)
        tmp.unlink(missing_ok=True)
        if cause is not None:
            raise OSError(cause.errno, cause.strerror, str(path)) from exc
        if isinstance(exc, OSError) and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    # Writers that replace the file give it their own mode (safetensors: 0600, unreadable to
    # the group a weights file is shared with); a published file gets what open() would give.
    os.chmod(tmp, 0o666 & ~_umask())
    publish(tmp, path, overwrite)
