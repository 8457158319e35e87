"""Atomic writes: the target is either the old file or the complete new one, never half of one."""

import pytest

from bitrap.atomic import atomic_path, write_text_atomic


def test_success_replaces_target_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "sub" / "report.json"
    write_text_atomic(target, "old")
    write_text_atomic(target, "new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["report.json"]


def test_failure_keeps_old_content_and_removes_temporary(tmp_path):
    target = tmp_path / "table.md"
    target.write_text("old table")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_path(target) as tmp:
            tmp.write_text("half a tab")
            raise RuntimeError("disk full")
    assert target.read_text() == "old table"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_failure_before_any_write_creates_nothing(tmp_path):
    target = tmp_path / "samples.npz"
    with pytest.raises(ValueError):
        with atomic_path(target):
            raise ValueError("bad input")
    assert list(tmp_path.iterdir()) == []
