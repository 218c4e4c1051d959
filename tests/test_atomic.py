"""Atomic writes: never half a file, never a replaced file without `overwrite`."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from chadet_core.atomic import atomic_write, publish, temporary_beside


def test_a_file_that_appears_while_streaming_is_kept_and_so_is_the_new_one_under_a_visible_name(tmp_path):
    target = tmp_path / "run.rrd"
    tmp = temporary_beside(target, ".rrd")
    tmp.write_text("new recording")
    target.write_text("the user's file")          # appears while the recording streams
    with pytest.raises(FileExistsError, match=f"{target} appeared.*kept as {tmp_path / 'run-2.rrd'}"):
        publish(tmp, target)
    # The new file takes the first free name a user sees.
    assert target.read_text() == "the user's file" and (tmp_path / "run-2.rrd").read_text() == "new recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run-2.rrd", "run.rrd"]
    tmp = temporary_beside(target, ".rrd")
    tmp.write_text("newer")
    publish(tmp, target, overwrite=True)
    assert target.read_text() == "newer" and not tmp.exists()


def test_atomic_write_refuses_an_existing_file_and_leaves_no_temporary_on_failure(tmp_path):
    target = tmp_path / "sub" / "out.json"
    atomic_write(target, lambda t: Path(t).write_text("1"))
    assert target.read_text() == "1" and oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    with pytest.raises(FileExistsError, match="already exists"):
        atomic_write(target, lambda t: Path(t).write_text("2"))

    def broken(t: str) -> None:
        Path(t).write_text("half")
        raise RuntimeError("disk went away")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken, overwrite=True)
    assert target.read_text() == "1" and sorted(p.name for p in target.parent.iterdir()) == ["out.json"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
