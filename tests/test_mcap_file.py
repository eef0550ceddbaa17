"""sources.mcap_file.McapFile: a failed write cuts the file at its last chunk, a retry keeps it
as <stem>.cut<N>.mcap (never overwritten) and starts a new one. Failures are injected as the
OSError a full disk raises (the kernel's own EFBIG is in test_reliability_outputs)."""
from __future__ import annotations

import errno

import pytest
pytest.importorskip("mcap", reason="needs mcap, not installed: the robot extra (pip install '.[robot]')")
from mcap.records import Message  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402

from edge_app.sources.mcap_file import McapFile


class Recorder:
    """A one-channel MCAP through McapFile; ``start_fails`` makes the next new file fail."""

    def __init__(self, path, retry_s=0.0):
        self.start_fails = False
        self.file = McapFile(path, self.start, retry_s)

    def start(self, fh):
        from mcap.writer import Writer

        if self.start_fails:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.w = Writer(fh, chunk_size=1 << 20)
        self.w.start(profile="", library="test")
        self.ch = self.w.register_channel("/n", "json", 0)
        return self.w

    def add(self, n, then_fail=False, always_fail=False):
        """``then_fail``: the disk fills while this add writes (once, as a real disk does);
        ``always_fail``: an add that fails every time it runs."""
        failing = [then_fail]

        def add():
            self.w.add_message(self.ch, log_time=n, publish_time=n, sequence=n, data=b"%d" % n)
            if failing[0] or always_fail:
                failing[0] = False
                raise OSError(errno.ENOSPC, "No space left on device")
        self.file.write(add)


def numbers(path):
    """Message sequence numbers, read front to back (a cut file has no summary)."""
    out = []
    with open(path, "rb") as fh:
        try:
            for r in StreamReader(fh, skip_magic=False).records:
                if isinstance(r, Message):
                    out.append(r.sequence)
        except Exception:  # noqa: BLE001 - a cut file ends where it breaks
            pass
    return out


def test_failure_cuts_to_the_last_chunk_then_a_retry_starts_a_new_file(tmp_path):
    path = tmp_path / "results.mcap"
    rec = Recorder(path, retry_s=3600.0)
    for n in range(3):
        rec.add(n)
    rec.file.flush()                                     # 0-2 are on disk
    rec.add(3)
    with pytest.raises(OSError):
        rec.add(4, then_fail=True)                       # the disk fills in the next chunk
    assert "No space left" in rec.file.failed
    assert numbers(path) == [0, 1, 2]                    # cut back to the last complete chunk
    with pytest.raises(OSError, match="not writing"):
        rec.add(5)
    rec.file.flush()                                     # retry not due yet: nothing changes
    assert rec.file.failed and not (tmp_path / "results.cut1.mcap").exists()
    rec.file.retry_s = 0.0
    rec.file.flush()                                     # due: the cut file is kept, a new one starts
    assert rec.file.failed is None and rec.file.resumed == 1
    assert rec.file.cut_files == [str(tmp_path / "results.cut1.mcap")]
    assert numbers(tmp_path / "results.cut1.mcap") == [0, 1, 2]
    assert numbers(path) == [3, 4] and rec.file.carried == 2   # the chunk that failed goes first
    rec.add(6)
    with pytest.raises(OSError):
        rec.add(7, then_fail=True)                       # full again: a second cut, the first kept
    rec.file.flush()
    rec.add(8)
    rec.file.close()
    assert numbers(tmp_path / "results.cut1.mcap") == [0, 1, 2]
    assert numbers(tmp_path / "results.cut2.mcap") == [3, 4]
    assert numbers(path) == [6, 7, 8]                    # only 5 (refused while full) is lost
    s = rec.file.stats()
    assert s["failures"] == 2 and s["resumed"] == 2 and s["failed"] is None and "No space" in s["last_failure"]
    assert s["carried"] == 4


def test_the_unwritten_chunk_survives_retries_on_a_still_full_disk(tmp_path):
    path = tmp_path / "raw.mcap"
    rec = Recorder(path)
    rec.add(0)
    rec.file.flush()
    rec.add(1)
    rec.add(2)
    flush = rec.w.flush

    def full():
        raise OSError(errno.ENOSPC, "No space left on device")
    rec.w.flush = full
    with pytest.raises(OSError):
        rec.file.flush()                                  # the chunk with 1 and 2 is not written
    assert numbers(path) == [0]
    rec.start_fails = True
    for _ in range(2):
        rec.file.flush()                                  # each retry fails at once: 1 and 2 still held
    rec.start_fails = False
    rec.file.flush()
    rec.add(3)
    rec.file.close()
    assert flush is not rec.w.flush                       # a new writer took them
    assert numbers(tmp_path / "raw.cut1.mcap") == [0] and numbers(path) == [1, 2, 3]
    assert rec.file.carried == 2


def test_a_retry_on_a_still_full_disk_leaves_no_empty_cut_files(tmp_path):
    path = tmp_path / "raw.mcap"
    rec = Recorder(path)
    rec.add(0)
    rec.file.flush()
    with pytest.raises(OSError):
        rec.add(1, then_fail=True)
    rec.start_fails = True
    for _ in range(3):
        rec.file.flush()                                  # each retry fails at once
    assert rec.file.failed and rec.file.failures == 4 and rec.file.resumed == 0
    assert rec.file.cut_files == [str(tmp_path / "raw.cut1.mcap")]   # only the file with data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw.cut1.mcap", "raw.mcap"]
    rec.start_fails = False
    rec.file.flush()
    rec.add(2)
    rec.file.close()
    assert numbers(tmp_path / "raw.cut1.mcap") == [0] and numbers(path) == [1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw.cut1.mcap", "raw.mcap"]


def test_an_add_that_always_fails_is_dropped_and_the_recording_goes_on(tmp_path):
    from edge_app.sources.mcap_file import CARRY_TRIES

    path = tmp_path / "results.mcap"
    rec = Recorder(path)
    rec.add(0)
    rec.file.flush()
    with pytest.raises(OSError):
        rec.add(1, always_fail=True)
    for _ in range(CARRY_TRIES + 1):
        rec.file.flush()                     # each new file fails on the carried add, then it is dropped
    assert rec.file.failed is None
    rec.add(2)
    rec.file.close()
    assert numbers(path) == [2] and rec.file.carried == 0


def test_a_rotation_without_room_for_the_summary_leaves_a_cut_file(tmp_path):
    path = tmp_path / "results.mcap"
    rec = Recorder(path)
    rec.add(0)
    rec.file.flush()
    rec.add(1)
    finish = rec.w.finish

    def full():
        finish()
        raise OSError(errno.ENOSPC, "No space left on device")
    rec.w.finish = full
    with pytest.raises(OSError):
        rec.file.rotate()
    assert rec.file.failed and not (tmp_path / "results.mcap.1").exists()
    assert numbers(path) == [0]                      # cut at the last complete chunk
    rec.file.flush()                                 # retry (retry_s 0): kept, a new file
    rec.add(2)
    rec.file.close()
    assert numbers(tmp_path / "results.cut1.mcap") == [0] and numbers(path) == [1, 2]
