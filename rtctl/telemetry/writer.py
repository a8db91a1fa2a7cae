"""Telemetry off the loop's timing: a preallocated ring the loop writes, a thread that empties it.

The loop's `TelemetryRing.record` copies one cycle into a flat preallocated buffer
(a single-producer / single-consumer ring: the loop only advances `written`, the
writer only advances `read`). When the ring is full the record is dropped and
counted (`dropped`), never blocked on. The `TelemetryWriter` thread takes rows in
small batches while the loop sleeps (`SlackGate`) and writes

* the CSV log: the HIL log's columns (rtctl.telemetry.records, engineering units), then the
  daemon's `ctl_id` (index in CONTROLLER_NAMES), `state_id` (index in STATE_NAMES),
  `overruns` (cumulative), `latency_s`, `compute_s`, `runaway_id` (while the fallback runs
  in place of a controller that ran away: the index of the cause in
  rtctl.runtime.runaway.RUNAWAY_KEYS, 1 tracking error, 2 innovation, 3 departure; else 0), `t_device_s` (the
  device's time of the sample the cycle read: it stands still when a read found no new
  frame, and jumps when the device fell behind or frames were lost), then the terms of every
  controller (NaN where that controller was not the one running), after `#` metadata lines
  (rtctl.telemetry.logfile: `pandas.read_csv(path, comment="#")`). With `rotate_bytes` the log goes on
  in `NAME.001.csv`, `NAME.002.csv`, ... once a part reaches that size, each part with its
  own metadata and header; with `keep_files` only the newest that many parts are kept. Rows
  are written whole or not at all (rtctl.telemetry.csvlog): after a write fails (a full disk,
  the directory gone at a rotation) the writer goes on emptying the ring and counts the rows
  it could not log in `rows_lost`, and `error` says why;
* optionally a live stream of UDP datagrams, one JSON object each, as PlotJuggler's
  "UDP Server" (JSON protocol) reads them: `{"timestamp": t_s, "rtctl": {column: value}}`
  with engineering-unit names, non-finite values left out.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import time
from array import array
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rtctl.reference import RefSample
from rtctl.telemetry.csvlog import CsvLog
from rtctl.telemetry.records import BASE_COLUMNS, csv_header, csv_scales, engineering_name

log = logging.getLogger("rtctl.telemetry.records")

DAEMON_COLUMNS: tuple[str, ...] = ("ctl_id", "state_id", "overruns", "latency_s", "compute_s",
                                   "runaway_id", "t_device_s")
FIXED_COLUMNS: tuple[str, ...] = BASE_COLUMNS + DAEMON_COLUMNS
N_FIXED = len(FIXED_COLUMNS)
_CTL_ID = len(BASE_COLUMNS)  # index of ctl_id in a record

class TelemetryRing:
    """Preallocated ring of cycle records; `record` is the loop's (non-blocking) call.

    `terms_by_id` maps a ctl_id to its controller's term names; the CSV columns are the
    fixed columns plus the union of those names, in order of first appearance.
    """

    def __init__(self, capacity: int, terms_by_id: Mapping[int, Sequence[str]]) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        names: list[str] = []
        for terms in terms_by_id.values():
            names.extend(n for n in terms if n not in names)
        self.columns: tuple[str, ...] = FIXED_COLUMNS + tuple(names)
        self.n_slots = max((len(t) for t in terms_by_id.values()), default=0)
        self._term_cols = {cid: np.array([N_FIXED + names.index(n) for n in terms], dtype=np.intp)
                           for cid, terms in terms_by_id.items()}
        self.capacity = capacity
        self.width = N_FIXED + self.n_slots
        self._buf = array("d", bytes(8 * capacity * self.width))
        self._view = np.frombuffer(self._buf, dtype=np.float64).reshape(capacity, self.width)
        self.written = 0   # records published by the producer
        self.read = 0      # records taken by the consumer
        self.dropped = 0   # records lost because the ring was full

    def record(self, t_s: float, ref: RefSample, y_m: float, x_true_m: float, force_n: float,
               u_cmd_a: float, u_a: float, ctl_id: int, state: int, overruns: int,
               latency_s: float, compute_s: float, terms: Sequence[float], runaway: int = 0,
               t_device_s: float = math.nan) -> None:
        """Copy one cycle in; drop (and count) it when the ring is full. Allocates nothing."""
        w = self.written
        if w - self.read >= self.capacity:
            self.dropped += 1
            return
        b = self._buf
        o = (w % self.capacity) * self.width
        b[o] = t_s
        b[o + 1] = ref.x_m
        b[o + 2] = ref.v_m_s
        b[o + 3] = y_m
        b[o + 4] = x_true_m
        b[o + 5] = force_n
        b[o + 6] = u_cmd_a
        b[o + 7] = u_a
        b[o + 8] = ctl_id
        b[o + 9] = state
        b[o + 10] = overruns
        b[o + 11] = latency_s
        b[o + 12] = compute_s
        b[o + 13] = runaway
        b[o + 14] = t_device_s
        i = o + N_FIXED
        end = o + self.width
        for v in terms:
            if i < end:
                b[i] = v
                i += 1
        while i < end:
            b[i] = math.nan
            i += 1
        self.written = w + 1

    def available(self) -> int:
        return self.written - self.read

    def take(self, max_rows: int) -> np.ndarray:
        """Up to `max_rows` oldest records (a copy, in ring layout), released to the producer."""
        r = self.read
        n = min(self.written - r, max_rows)
        if n <= 0:
            return self._view[:0].copy()
        start = r % self.capacity
        n = min(n, self.capacity - start)
        rows = self._view[start:start + n].copy()
        self.read = r + n
        return rows

    def expand(self, rows: np.ndarray) -> np.ndarray:
        """Ring-layout rows -> CSV columns (SI): each controller's terms into its own columns."""
        out = np.full((len(rows), len(self.columns)), math.nan)
        out[:, :N_FIXED] = rows[:, :N_FIXED]
        ids = rows[:, _CTL_ID]
        for cid, cols in self._term_cols.items():
            mask = ids == cid
            if len(cols) and mask.any():
                out[np.ix_(mask, cols)] = rows[mask, N_FIXED:N_FIXED + len(cols)]
        return out


def log_ring(capacity: int) -> TelemetryRing:
    """A ring in the log's columns: the fixed columns, then every controller's terms
    (rtctl.controllers.term_names_of), whichever controllers a run uses."""
    from rtctl.controllers import CONTROLLER_NAMES, controller_id, term_names_of

    return TelemetryRing(capacity, {controller_id(n): term_names_of(n) for n in CONTROLLER_NAMES})


class TelemetryWriter:
    """The thread that empties a `TelemetryRing` into a CSV file and/or a UDP JSON stream.

    `gate` (a rtctl.runtime.slack_gate.SlackGate) times each batch into the loop's sleep. `stop()`
    writes every record still in the ring, flushes and closes.
    """

    def __init__(self, ring: TelemetryRing, *, csv_path: str | os.PathLike[str] | None = None,
                 udp_addr: tuple[str, int] | None = None, udp_every: int = 20, gate: Any = None,
                 batch_rows: int = 64, idle_s: float = 0.02,
                 metadata: Mapping[str, str] | None = None, overwrite: bool = False,
                 rotate_bytes: int = 0, keep_files: int = 0) -> None:
        self.ring = ring
        self.csv_path = csv_path
        self._log = None if csv_path is None else CsvLog(
            os.fspath(csv_path), csv_header(ring.columns), metadata or {}, overwrite=overwrite,
            rotate_bytes=rotate_bytes, keep_files=keep_files)
        self.udp_addr = udp_addr
        self.udp_every = max(1, int(udp_every))
        self.gate = gate
        self.batch_rows = batch_rows
        self.idle_s = idle_s
        self.udp_sent = 0
        self.udp_errors = 0
        self._error: str | None = None
        self._sock: socket.socket | None = None
        self._opened = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._scales = csv_scales(ring.columns)
        self._fmt = ",".join(["%.9g"] * len(ring.columns)) + "\n"
        self._eng = [engineering_name(c)[0] for c in ring.columns]
        self._n_seen = 0
        self._row_s = 15e-6  # running estimate of the CPU time per row, for the gate's budget
        # One burst holds the interpreter lock while the loop sleeps: a third of a period at most.
        period = getattr(getattr(gate, "loop", None), "period_s", None)
        self.burst_s = 0.3 * period if period else 300e-6

    @property
    def parts(self) -> list[str]:
        """Every log file written, oldest first (kept or not)."""
        return [] if self._log is None else self._log.parts

    @property
    def rows_written(self) -> int:
        return 0 if self._log is None else self._log.rows_written

    @property
    def rows_lost(self) -> int:
        """Rows taken from the ring but not in the log: the log failed (see `error`)."""
        return 0 if self._log is None else self._log.rows_lost

    @property
    def error(self) -> str | None:
        """Why the writer stopped logging (None: it did not)."""
        return self._error or (None if self._log is None else self._log.error)

    def open(self) -> None:
        """Open the outputs (CSV header written now). Raises ConfigError or OSError.

        `udp_addr` must hold a numeric address (rtctl.telemetry.udp_target): a name would be
        looked up at every datagram, in the writer's thread."""
        if self._log is not None and not self._log.is_open:
            self._log.open()
        if self.udp_addr is not None and self._sock is None:
            family = socket.AF_INET6 if ":" in self.udp_addr[0] else socket.AF_INET
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        self._opened = True

    def start(self) -> None:
        """Open the outputs if not yet done and start the thread (with no output it still
        empties the ring, so nothing counts as dropped)."""
        if not self._opened:
            self.open()
        self._thread = threading.Thread(target=self._run, name="rtctl-telemetry", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Write everything left, flush, close. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self._drain()
        self._close()

    def _run(self) -> None:
        ring = self.ring
        try:
            while not self._stop.is_set():
                self._stop.wait(self.idle_s)
                # Everything that arrived, in batches sized to fit the loop's sleep, each timed into it.
                while ring.available() and not self._stop.is_set():
                    n = max(1, min(self.batch_rows, int(self.burst_s / self._row_s)))
                    if self.gate is not None:
                        self.gate.wait(n * self._row_s + 30e-6)
                    t = time.thread_time()  # CPU time: waits for the interpreter lock do not count
                    rows = ring.take(n)
                    self._emit(rows)
                    if len(rows):
                        per_row = (time.thread_time() - t) / len(rows)
                        self._row_s = min(max(0.8 * self._row_s + 0.2 * per_row, 1e-6), self.burst_s)
        except Exception as exc:  # noqa: BLE001 - reported in status; the loop must keep running
            self._error = f"{type(exc).__name__}: {exc}"
            log.error("telemetry writer stopped: %s", self._error)

    def _drain(self) -> None:
        try:
            while self.ring.available():
                self._emit(self.ring.take(4096))
        except Exception as exc:  # noqa: BLE001
            self._error = f"{type(exc).__name__}: {exc}"
            log.error("telemetry: could not write the last records: %s", self._error)

    def _emit(self, rows: np.ndarray) -> None:
        if not len(rows) or (self._log is None and self._sock is None):
            return
        if self._log is not None and not self._log.is_open:
            self._log.write("", len(rows))    # the log failed: counted, not formatted
            if self._sock is None:
                return
        out = self.ring.expand(rows)
        if self._log is not None and self._log.is_open:
            eng = out * self._scales
            self._log.write((self._fmt * len(eng)) % tuple(eng.ravel().tolist()), len(eng))
        if self._sock is not None:
            self._stream(out)

    def _stream(self, out: np.ndarray) -> None:
        every = self.udp_every
        first = (-self._n_seen) % every
        self._n_seen += len(out)
        for row in out[first::every]:
            values = {name: v for name, v in zip(self._eng, (row * self._scales).tolist())
                      if math.isfinite(v)}
            msg = json.dumps({"timestamp": float(row[0]), "rtctl": values}).encode()
            try:
                self._sock.sendto(msg, self.udp_addr)  # type: ignore[union-attr]
                self.udp_sent += 1
            except OSError:
                self.udp_errors += 1

    def _close(self) -> None:
        if self._log is not None:
            self._log.close()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
