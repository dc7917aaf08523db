"""A full or read-only disk while writing tables: one line naming the file, and the old tables stay,
all of them (simulated: os.fsync fails with ENOSPC, as delayed allocation does on a full disk; the
project runs as root, so permission bits cannot make a folder read-only)."""
from __future__ import annotations

import errno
import os

import pytest
from test_writer_fakes import write_fake_dataset

from simscenes.errors import disk_error_line, naming

VERSION = "v1.0-test"


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_full_disk_while_writing_tables_leaves_every_old_table(tmp_path, monkeypatch):
    from simscenes.writer import jsonio
    from simscenes.writer.config import WriterConfig
    from simscenes.writer.dataset import assemble_dataset

    write_fake_dataset(tmp_path, VERSION)
    before = _files(tmp_path)
    calls = []

    def fsync_fills_the_disk(fd):
        calls.append(fd)
        if len(calls) == 6:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(jsonio.os, "fsync", fsync_fills_the_disk)
    gen = {"version": "test", "preset": "fake", "seed": 8, "hide_cues": False, "config": {}}
    with pytest.raises(OSError) as err:
        assemble_dataset(tmp_path, VERSION, [], gen, WriterConfig(), seed=8)  # no scenes: every table changes
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(tmp_path / VERSION / "calibrated_sensor.json")
    assert _files(tmp_path) == before  # the map mask's and five tables' temp files are gone, no table was replaced
    assert disk_error_line(err.value) == (
        f"cannot write {tmp_path / VERSION / 'calibrated_sensor.json'}: No space left on device (free some space, then run "
        "the same command again; what was finished is kept)")


def test_disk_error_line_names_only_disk_errors(tmp_path):
    with pytest.raises(OSError) as err, naming(tmp_path / "x.json"):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
    assert disk_error_line(err.value) == (
        f"cannot write {tmp_path / 'x.json'}: Read-only file system (the file system is read-only; use another "
        "folder, then run the same command again; what was finished is kept)")
    assert disk_error_line(OSError(errno.EIO, "I/O error", "f")) is None  # not a full disk: a real failure
