"""gtsjax.atomic: a destination file is the old one or the complete new one, never half written."""

import pytest

from gtsjax import atomic


def test_successful_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    dest = tmp_path / "sub" / "run.json"
    atomic.write_text(dest, "first")
    atomic.write_text(dest, "second")
    assert dest.read_text() == "second"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["run.json"]


@pytest.mark.parametrize("durable", [False, True])
def test_an_error_while_writing_keeps_the_old_file_and_removes_the_temporary(tmp_path, durable):
    dest = tmp_path / "policy.safetensors"
    dest.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic.atomic_path(dest, durable=durable) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"half of the new")
            raise RuntimeError("disk full")
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.safetensors"]


def test_durable_write_is_complete(tmp_path):
    dest = tmp_path / "ckpt.bin"
    with atomic.atomic_path(dest, durable=True) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"x" * 100_000)
    assert dest.read_bytes() == b"x" * 100_000


def test_replaced_files_get_the_usual_permissions_not_0600(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        dest = tmp_path / "config.json"
        atomic.write_text(dest, "{}")
        assert dest.stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(umask)
