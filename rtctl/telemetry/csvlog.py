"""The CSV log on disk: whole rows only, rotation into parts, and an honest count of what a
failure cost.

Rows are written with `os.write` in whole batches, never through a buffer that a full disk
could cut mid-row: when a write fails (ENOSPC, EFBIG, EIO, a vanished directory at a
rotation), the part is truncated back to the end of the last batch written whole, closed, and
every row from then on is counted in `rows_lost` instead of being written. `error` holds the
first failure; nothing raises into the writer's thread.
"""

from __future__ import annotations

import glob
import logging
import os
from collections.abc import Mapping
from typing import IO

from rtctl.core.schema import ConfigError
from rtctl.telemetry.logfile import open_log, remove_quietly, write_header

log = logging.getLogger("rtctl.telemetry.records")


def part_path(path: str, k: int) -> str:
    """The k-th part of the log at `path`: NAME.001.csv, NAME.002.csv, ..."""
    stem, ext = os.path.splitext(path)
    return f"{stem}.{k:03d}{ext or '.csv'}"


def check_parts(path: str, *, overwrite: bool) -> None:
    """ConfigError (one line) when a part an earlier run left is where rotation would write.

    Checked before the run (a part found only at rotation would end the log mid-run); with
    `overwrite` the rotation replaces them as the first part is replaced.
    """
    if overwrite:
        return
    stem, ext = os.path.splitext(path)
    found = sorted(glob.glob(f"{glob.escape(stem)}.[0-9][0-9][0-9]{glob.escape(ext or '.csv')}"))
    if found:
        raise ConfigError(f"log {path}: {found[0]} (a part of an earlier run) is in the way of the log's "
                          "rotation; remove it, give another path or --overwrite")


class CsvLog:
    """The log file and its rotated parts; `write` takes a batch of formatted rows."""

    def __init__(self, path: str, header: str, metadata: Mapping[str, str], *, overwrite: bool = False,
                 rotate_bytes: int = 0, keep_files: int = 0) -> None:
        self.path = path
        self.header = header
        self.metadata = dict(metadata)
        self.overwrite = overwrite
        self.rotate_bytes = int(rotate_bytes)
        self.keep_files = int(keep_files)
        self.parts: list[str] = []     # every file written, oldest first (kept or not)
        self.rows_written = 0
        self.rows_lost = 0             # rows after a failure: not in any file
        self.error: str | None = None
        self._file: IO[str] | None = None
        self._whole = 0                # bytes of the part that end in a whole row
        self._part_bytes = 0

    @property
    def is_open(self) -> bool:
        return self._file is not None

    def open(self) -> None:
        """The first part (metadata and header written and synced now). Raises ConfigError."""
        self._open_part(self.path)

    def _open_part(self, path: str) -> None:
        f = open_log(path, overwrite=self.overwrite)
        try:
            meta = dict(self.metadata)
            if self.parts:
                meta.update(part=str(len(self.parts)), previous_part=self.parts[-1])
            write_header(f, meta, self.header, name=f"log {path}")
            self._whole = os.lseek(f.fileno(), 0, os.SEEK_CUR)
        except Exception:
            f.close()
            remove_quietly([path])
            raise
        self._file = f
        self._part_bytes = 0
        self.parts.append(path)

    def write(self, text: str, n_rows: int) -> None:
        """Append `n_rows` whole rows; after a failure, count them lost. Never raises."""
        if self._file is None:
            self.rows_lost += n_rows
            return
        data = text.encode()
        fd = self._file.fileno()
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        except OSError as exc:
            self._cut_back(fd)
            self.rows_lost += n_rows
            self._fail(f"cannot write {self.parts[-1]}: {exc.strerror or exc}")
            return
        self._whole += len(data)
        self.rows_written += n_rows
        self._part_bytes += len(data)
        if self.rotate_bytes > 0 and self._part_bytes >= self.rotate_bytes:
            self._rotate()

    def _cut_back(self, fd: int) -> None:
        """Drop a partly written batch: the part ends with its last whole row."""
        try:
            os.ftruncate(fd, self._whole)   # shrinking needs no space
        except OSError:
            pass

    def _rotate(self) -> None:
        """Close the full part, go on in the next; drop the oldest beyond `keep_files`."""
        self.close()
        nxt = part_path(self.path, len(self.parts))
        try:
            self._open_part(nxt)
        except (ConfigError, OSError) as exc:
            self._fail(f"cannot rotate to {nxt}: {exc}")
            return
        if self.keep_files > 0:
            kept = [p for p in self.parts if os.path.exists(p)]
            remove_quietly(kept[:-self.keep_files])
        log.info("telemetry: log continues in %s", self.parts[-1])

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = why
            log.error("telemetry: %s; the rows from now on are not logged (counted lost)", why)
        self.close()

    def close(self) -> None:
        """Sync and close the open part (its rows are whole). Idempotent."""
        f, self._file = self._file, None
        if f is None:
            return
        try:
            os.fsync(f.fileno())
        except OSError:
            pass
        try:
            f.close()   # its buffer is empty: rows go through os.write
        except OSError:
            pass
