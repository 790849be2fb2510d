"""The content-addressed file store: a blob is named by its sha256, written once, never half-written."""

from __future__ import annotations

import hashlib

from app.store import files


def test_a_blob_is_stored_under_its_sha256_and_reads_back_identical():
    data = b"posselt policy bytes" * 1000
    sha = files.put_bytes(data)
    assert sha == hashlib.sha256(data).hexdigest()
    assert files.read_bytes(sha) == data
    assert files.blob_path(sha).name == sha


def test_storing_the_same_bytes_twice_keeps_one_blob_and_leaves_no_temporary_files(tmp_path):
    source = tmp_path / "checkpoint.pt"
    source.write_bytes(b"x" * 100_000)
    assert files.put_file(source) == files.put_bytes(source.read_bytes())
    assert not list(files.root().glob(".incoming-*"))
