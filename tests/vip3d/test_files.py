"""vip3d.files: a write is all old or all new; a failed one leaves the old file and no temp file."""
import errno
import os

import pytest

from vip3d.files import (TEMP_NAME, atomic_path, temp_path, write_json_atomic, write_many_atomic,
                         write_text_atomic)


def test_writes_land_whole_and_leave_no_temp_file(tmp_path):
    write_json_atomic(tmp_path / "sub" / "a.json", {"x": [1, 2.5], "y": None})
    write_text_atomic(tmp_path / "sub" / "b.txt", "héllo\n")
    assert (tmp_path / "sub" / "a.json").read_bytes() == b'{"x": [1, 2.5], "y": null}'
    assert (tmp_path / "sub" / "b.txt").read_bytes() == "héllo\n".encode()
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["a.json", "b.txt"]


def test_temp_name_is_hidden_and_carries_the_pid(tmp_path):
    tmp = temp_path(tmp_path / "checkpoint.pt")
    assert tmp.name == f".checkpoint.pt.tmp{os.getpid()}"
    assert int(TEMP_NAME.match(tmp.name).group(1)) == os.getpid()


def test_a_failing_writer_keeps_the_old_file(tmp_path):
    path = tmp_path / "m.json"
    path.write_text("old")
    with pytest.raises(ValueError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise ValueError("the writer broke")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["m.json"]


def test_a_full_disk_names_the_file_and_moves_none_in(tmp_path, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text("old a")
    calls = []

    def full_on_second(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full_on_second)
    with pytest.raises(OSError) as err:
        write_many_atomic({a: b"new a", b: b"new b"})
    assert err.value.filename == str(b) and err.value.errno == errno.ENOSPC
    assert a.read_text() == "old a" and sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]
