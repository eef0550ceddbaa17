"""An MCAP file that survives a crash, a full disk and its own deletion.

Shared by the raw-frame recording (``sources.recording.FrameRecorder``) and the results
recording (``runtime.outputs.mcap_results``). ``flush()`` ends the chunk in progress and
writes it, so a crash loses at most what came after the last flush. A failed write (disk
full, I/O error) cuts the file back to its last complete chunk, so it stays readable with
a streaming reader up to there, and writing stops; every ``retry_s`` a later ``flush()``
keeps that file as ``<stem>.cut<N><suffix>`` (N = 1, 2, ...: never overwritten; one that
holds no message is removed) and starts the recording again under its own name. The
messages added since the last flush (the chunk that could not be written) are kept in
memory and written first into the new file, so a full disk loses only what arrives while
it is full. A file removed under the writer is started again at the next flush, with the
messages it had not written yet. ``rotate()`` finishes the file (summary and index) and keeps it as
``<name>.<N>`` (the next free N: never over an older one). A file already there when the
writer starts (an earlier run, a crash) is kept the same way, never truncated.
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Callable, Optional

log = logging.getLogger(__name__)

CARRY_TRIES = 3     # new files that may fail while writing a failed file's last adds


def next_numbered(path: Path) -> Path:
    """``<name>.<N>`` with N one above the highest one present (1 when none)."""
    path = Path(path)
    taken = [int(p.name[len(path.name) + 1:]) for p in path.parent.glob(path.name + ".*")
             if p.name[len(path.name) + 1:].isdigit()]
    return path.with_name(f"{path.name}.{max(taken, default=0) + 1}")


def keep_aside(path: Path) -> Optional[Path]:
    """Rename a non-empty ``path`` to its next numbered name (an earlier run's output is
    kept, never truncated); returns where it went, or None when there was nothing."""
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            return None
    except FileNotFoundError:
        return None
    dest = next_numbered(path)
    os.rename(path, dest)
    log.info("%s: kept the earlier file as %s", path, dest.name)
    return dest


class _DirectFile:
    """An unbuffered file whose ``write`` writes every byte or raises. Nothing waits in a
    buffer, so after a failed write the file can be cut at a known offset and nothing
    reaches it later (a Python buffer would be written out when closed or collected)."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0), 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def fileno(self) -> int:
        return self._fd

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


class McapFile:
    """``start(fh)`` begins a new file on the open handle and returns its started
    ``mcap.writer.Writer`` (schemas and channels registered); it is called again for each
    new file (after a removal, a rotation or a failure)."""

    def __init__(self, path: str | Path, start: Callable, retry_s: float = 10.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._start = start
        self.retry_s = float(retry_s)
        self.failed: Optional[str] = None   # why writing stopped; None while writing
        self.last_failure: Optional[str] = None
        self.failures = self.resumed = self.reopened = self.rotations = 0
        self.cut_files: list[str] = []      # files cut short by a failure, oldest first
        self.carried = 0                    # adds written again into a new file after a failure
        self._unflushed: list[Callable] = []   # adds since the last complete chunk on disk
        self._carry: list[Callable] = []       # those of a failed file, for the next one
        self._carry_tries = 0
        self._failed_at = 0.0
        self._fh = None
        self._open()

    def _open(self) -> None:
        keep_aside(self.path)
        self._fh = _DirectFile(self.path)
        self._good = self._header_end = 0    # end of the last complete chunk / of the header
        self._ino = os.fstat(self._fh.fileno()).st_ino
        try:
            self.writer = self._start(self._fh)
            self.writer.flush()
            self._good = self._header_end = self._fh.tell()
        except OSError as e:
            self._fail(e)
            raise

    def write(self, add: Callable[[], None]) -> None:
        """Run ``add()`` (which adds messages to the writer); a failure cuts the file."""
        if self.failed:
            raise OSError(f"{self.path}: not writing until the next retry ({self.failed})")
        self._unflushed.append(add)    # kept even when it fails: its messages went to the failed chunk
        try:
            add()
        except OSError as e:
            self._fail(e)
            raise

    def tell(self) -> int:
        return self._fh.tell()

    def flush(self) -> None:
        """End the chunk in progress and write it; retry after a failure when due."""
        if self.failed:
            if time.monotonic() - self._failed_at >= self.retry_s:
                self._resume()
            return
        if self._removed():
            log.warning("%s: removed while writing; starting it again", self.path)
            self._carry, self._unflushed = self._unflushed, []
            self._abandon()
            self._open()
            self.reopened += 1
            self._write_carried()
            return
        self._flush_chunk()

    def _flush_chunk(self) -> None:
        try:
            self.writer.flush()
        except OSError as e:
            self._fail(e)
            raise
        self._good = self._fh.tell()
        self._unflushed = []

    def _write_carried(self) -> None:
        """Write the messages a failed or removed file did not get, as one chunk."""
        carry, self._carry = self._carry, []
        if not carry:
            return
        self._carry_tries += 1
        if self._carry_tries > CARRY_TRIES:    # an add that fails every time must not stop the recording
            log.error("%s: %d unwritten adds failed %d times in new files; dropped", self.path,
                      len(carry), CARRY_TRIES)
            self._carry_tries = 0
            return
        self._unflushed = list(carry)      # a failure on the way keeps all of them for the next try
        try:
            for add in carry:
                add()
        except OSError as e:
            self._fail(e)
            return
        try:
            self._flush_chunk()
        except OSError:
            return
        self.carried += len(carry)
        self._carry_tries = 0

    def rotate(self) -> None:
        """Finish this file, keep it as ``<name>.<N>`` (the next free N), start anew."""
        try:
            self.writer.finish()
        except OSError as e:
            self._fail(e)     # no room for the summary: the file stays cut at its last chunk
            raise
        self._unflushed = []
        self._fh.close()
        os.rename(self.path, next_numbered(self.path))
        self._open()
        self.rotations += 1

    def close(self) -> None:
        """Finish the file (summary and index); a failed one stays cut at its last chunk."""
        if self.failed:
            if self._carry:
                log.error("%s: closed while failing (%s); %d adds since its last chunk were not written",
                          self.path, self.failed, len(self._carry))
            return
        try:
            self.writer.finish()
        except OSError as e:
            self._fail(e)
            raise
        self._fh.close()

    def stats(self) -> dict:
        return {"failed": self.failed, "last_failure": self.last_failure, "failures": self.failures,
                "resumed": self.resumed, "reopened": self.reopened, "rotations": self.rotations,
                "cut_files": list(self.cut_files), "carried": self.carried}

    def _resume(self) -> None:
        try:
            if self._good > self._header_end:     # it holds messages: keep it
                cut = self._cut_name()
                os.replace(self.path, cut)
                self.cut_files.append(str(cut))
            else:                                 # a header at most (a retry that failed)
                os.remove(self.path)
        except FileNotFoundError:
            pass
        self.failed = None
        try:
            self._open()
        except OSError:
            return          # still full: _open recorded the failure, the next retry is due later
        self.resumed += 1
        log.warning("%s: writing again (the part before the failure is %s; %d unwritten adds go first)",
                    self.path, self.cut_files[-1] if self.cut_files else "empty", len(self._carry))
        self._write_carried()

    def _cut_name(self) -> Path:
        n = 1
        while (p := self.path.with_name(f"{self.path.stem}.cut{n}{self.path.suffix}")).exists():
            n += 1
        return p

    def _removed(self) -> bool:
        try:
            return os.stat(self.path).st_ino != self._ino
        except FileNotFoundError:
            return True

    def _fail(self, e: BaseException) -> None:
        """Cut the file back to its last complete chunk and stop writing until a retry."""
        self.failed = self.last_failure = f"{type(e).__name__}: {e}"
        self._carry, self._unflushed = self._carry + self._unflushed, []
        self.failures += 1
        self._failed_at = time.monotonic()
        log.error("%s: write failed (%s); the file ends at its last flush, %d adds since then are kept "
                  "for the next file, retrying in %.0f s", self.path, e, len(self._carry), self.retry_s)
        try:
            os.ftruncate(self._fh.fileno(), self._good)
        except OSError:
            pass
        self._abandon()

    def _abandon(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass
