"""The store's record of a stage's files: what changed since the stage wrote them."""

from __future__ import annotations

from pipeline.run.store import changed_outputs, output_digests


def test_changed_outputs_names_edited_and_removed_files(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.csv").write_text("x\n")
    (tmp_path / "sub" / "b.npy").write_bytes(b"\x00\x01")
    (tmp_path / "manifest.json").write_text("{}")
    digests = output_digests(tmp_path)
    assert sorted(digests) == ["a.csv", "sub/b.npy"]
    assert all(len(d) == 64 for d in digests.values())
    manifest = {"file_sha256": digests}
    assert changed_outputs(tmp_path, manifest) == []
    (tmp_path / "a.csv").write_text("yz\n")  # another size: the digest cache keys on it
    (tmp_path / "sub" / "b.npy").unlink()
    assert changed_outputs(tmp_path, manifest) == ["a.csv", "sub/b.npy"]
    assert changed_outputs(tmp_path, {}) == []  # a manifest written before the digests
