"""Atomic writes: the output appears complete or not at all, and a failed write leaves no
file behind (neither a partial output nor its temporary)."""

from __future__ import annotations

import pytest

from mbesreg._atomic import atomic_dir, atomic_file, write_text_atomic


class Boom(RuntimeError):
    pass


def _fail_while_writing(context, write):
    """Enter ``context``, ``write(tmp)`` and raise :class:`Boom` (holding ``tmp``) inside it."""
    with context as tmp:
        write(tmp)
        raise Boom(tmp)


def test_atomic_file_renames_on_success_and_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "sub" / "table.csv"
    with atomic_file(out) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".table.csv.tmp-")
        tmp.write_text("a,b\n")
        assert not out.exists()  # not there before the writer is done
    assert out.read_text() == "a,b\n"
    with pytest.raises(Boom):
        _fail_while_writing(atomic_file(out), lambda tmp: tmp.write_text("half"))
    assert out.read_text() == "a,b\n"  # the old file untouched
    assert sorted(p.name for p in out.parent.iterdir()) == ["table.csv"]
    new = tmp_path / "new.csv"
    with pytest.raises(Boom) as err:
        _fail_while_writing(atomic_file(new), lambda tmp: tmp.write_text("half"))
    tmp = err.value.args[0]
    assert tmp.parent == tmp_path and not new.exists() and not tmp.exists()


def test_atomic_file_with_a_fixed_temporary_name(tmp_path):
    out = tmp_path / "model.pt"
    with atomic_file(out, tmp_name=".model.pt.new") as tmp:
        assert tmp == tmp_path / ".model.pt.new"
        tmp.write_bytes(b"weights")
    assert out.read_bytes() == b"weights" and not tmp.exists()
    with pytest.raises(Boom):
        _fail_while_writing(
            atomic_file(out, tmp_name=".model.pt.new"), lambda tmp: tmp.write_bytes(b"other")
        )
    assert out.read_bytes() == b"weights"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_write_text_atomic(tmp_path):
    out = tmp_path / "config.json"
    write_text_atomic(out, "{}\nx\n", encoding="utf-8", newline="\r\n")
    assert out.read_bytes() == b"{}\r\nx\r\n"
    with pytest.raises(TypeError):
        write_text_atomic(out, 3)  # not a text: nothing written, the old file kept
    assert out.read_bytes() == b"{}\r\nx\r\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.json"]


def test_atomic_dir_replaces_only_when_complete(tmp_path):
    out = tmp_path / "store.zarr"
    with atomic_dir(out) as tmp:
        tmp.mkdir()
        (tmp / "zarr.json").write_text("1")
    assert (out / "zarr.json").read_text() == "1"

    def half_store(tmp):
        tmp.mkdir()
        (tmp / "zarr.json").write_text("2")

    with pytest.raises(Boom):
        _fail_while_writing(atomic_dir(out), half_store)
    assert (out / "zarr.json").read_text() == "1"
    assert [p.name for p in tmp_path.iterdir()] == ["store.zarr"]
    with atomic_dir(out) as tmp:
        tmp.mkdir()
        (tmp / "other.json").write_text("3")
    assert [p.name for p in out.iterdir()] == ["other.json"]
