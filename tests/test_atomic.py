"""Atomic writes: complete files or none, usual permissions."""

import os
import stat

import pytest

from drake_riskview.atomic import atomic_path, write_json


def test_write_is_complete_and_readable_by_others(tmp_path):
    p = tmp_path / "sub" / "m.json"
    write_json(p, {"a": 1})
    assert p.read_text().strip() == '{\n  "a": 1\n}'
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask
    assert [f.name for f in p.parent.iterdir()] == ["m.json"]


def test_failed_write_leaves_nothing(tmp_path):
    p = tmp_path / "x.txt"
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
