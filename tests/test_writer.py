"""cosim.writer and Folder's file methods, directly: what lands, what is refused, what is never touched."""

import json
import os
import stat

import pytest

from cosim import writer
from cosim.errors import ResultsError
from cosim.folders import LOCK, MANIFEST, Folder


@pytest.fixture
def folder(tmp_path):
    held = Folder.claim(tmp_path / "run", "run", {"test": 1})
    yield held
    held.release()


def manifest_of(folder) -> dict:
    return json.loads((folder.path / MANIFEST).read_bytes())


def test_claim_writes_the_kind_first_and_every_save_keeps_it(folder):
    assert manifest_of(folder)["kind"] == "simulated"
    folder.manifest["run"] = {"recipe": {}}          # what _FileSink does: the run table rewritten
    folder.save()
    assert manifest_of(folder)["kind"] == "simulated"


def test_save_refuses_to_change_the_kind(folder):
    folder.manifest["kind"] = "manual"
    with pytest.raises(RuntimeError, match="a run's kind cannot change: simulated -> manual"):
        folder.save()
    assert manifest_of(folder)["kind"] == "simulated"


def test_claim_refuses_an_unknown_kind(tmp_path):
    with pytest.raises(ValueError, match="run_kind"):
        Folder.claim(tmp_path / "run", "run", {}, run_kind="robot")
    assert not (tmp_path / "run" / MANIFEST).exists()


def test_a_file_lands_whole_in_a_new_inode_and_a_hard_linked_copy_stays_as_it_was(folder, tmp_path):
    folder.write("trials/trial_00000.parquet", b"first")
    mine = tmp_path / "mine.parquet"
    os.link(folder.path / "trials" / "trial_00000.parquet", mine)      # a user's second name for it
    folder.write("trials/trial_00000.parquet", b"second")
    assert (folder.path / "trials" / "trial_00000.parquet").read_bytes() == b"second"
    assert mine.read_bytes() == b"first"
    assert not [p for p in (folder.path / "trials").iterdir() if p.name.endswith(".partial")]


def test_open_for_child_gives_a_new_file_listed_without_checksum(folder):
    (folder.path / "run.rrd").write_bytes(b"an earlier recording")
    fd = folder.open_for_child("run.rrd")
    try:
        assert not os.get_inheritable(fd)            # handed over with pass_fds only
        os.write(fd, b"the child's bytes")
    finally:
        os.close(fd)
    assert (folder.path / "run.rrd").read_bytes() == b"the child's bytes"
    assert manifest_of(folder)["files"]["run.rrd"] is None


@pytest.mark.parametrize("target", ["file", "dangling", "folder"])
def test_open_for_child_refuses_a_link(folder, tmp_path, target):
    victim = tmp_path / "victim"
    if target == "file":
        victim.write_bytes(b"mine")
    elif target == "folder":
        victim.mkdir()
    (folder.path / "run.rrd").symlink_to(victim)
    with pytest.raises(ResultsError, match="run.rrd: is a symbolic link"):
        folder.open_for_child("run.rrd")
    assert (victim.read_bytes() == b"mine") if target == "file" else True
    assert not victim.exists() if target == "dangling" else True


def test_a_transaction_lands_all_or_nothing(folder):
    folder.write("next_input.csv", b"u0")
    with pytest.raises(KeyError):
        with folder.transaction():
            folder.write("trials/trial_00000.parquet", b"trial 0")
            folder.write("next_input.csv", b"u1")
            raise KeyError("stopped")
    assert (folder.path / "next_input.csv").read_bytes() == b"u0"
    assert "trials/trial_00000.parquet" not in manifest_of(folder)["files"]
    assert not list(folder.path.rglob("*.pending"))
    with folder.transaction():
        folder.write("trials/trial_00000.parquet", b"trial 0")
        folder.write("next_input.csv", b"u1")
        assert folder.read("next_input.csv") == b"u1"          # the newest, still pending
        assert (folder.path / "next_input.csv").read_bytes() == b"u0"
    assert (folder.path / "next_input.csv").read_bytes() == b"u1"
    assert "pending" not in manifest_of(folder) and "trials/trial_00000.parquet" in manifest_of(folder)["files"]


def test_a_committed_transaction_cut_short_is_rolled_forward_by_reopen(folder):
    folder.write("next_input.csv", b"u0")
    with folder.transaction():
        folder.write("next_input.csv", b"u1")
        folder.remove("summary.json")
    # as after a kill between the commit and the rename: the pending file back, the manifest committed
    (folder.path / "next_input.csv").rename(folder.path / "next_input.csv.pending")
    manifest = manifest_of(folder)
    manifest["pending"] = {"files": {"next_input.csv": __import__("hashlib").sha256(b"u1").hexdigest()},
                           "removed": []}
    (folder.path / MANIFEST).write_text(json.dumps(manifest))
    folder.release()
    again = Folder.reopen(folder.path, "run")
    try:
        assert (folder.path / "next_input.csv").read_bytes() == b"u1"
        assert "pending" not in manifest_of(again)
    finally:
        again.release()


def test_the_lock_holds_the_pid_and_a_hard_linked_lock_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    mine = tmp_path / "mine.txt"
    mine.write_text("12345\n")
    os.link(mine, run / LOCK)
    with pytest.raises(ResultsError, match="a hard link"):
        Folder.claim(run, "run", {})
    assert mine.read_text() == "12345\n"
    (run / LOCK).unlink()
    held = Folder.claim(run, "run", {})
    try:
        assert (run / LOCK).read_text() == f"{os.getpid()}\n"
    finally:
        held.release()


def test_kill_at_is_read_once_and_zero_when_unset():
    assert writer.KILL_AT == 0          # the suite runs without it: every point costs one comparison


def test_read_file_refuses_a_fifo_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    fd = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        with pytest.raises(OSError, match="FIFO"):
            writer.read_file(fd, "fifo", tmp_path / "fifo")
    finally:
        os.close(fd)
    assert stat.S_ISFIFO(os.lstat(tmp_path / "fifo").st_mode)
