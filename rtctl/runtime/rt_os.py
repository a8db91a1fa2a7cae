"""Opt-in OS settings for the real-time loop: SCHED_FIFO, CPU affinity, mlockall, PM QoS, frozen gc.

Each setting that fails (usually: no permission) is reported once, as a warning, and
the run carries on without it. Scheduling and affinity apply to the calling thread
only (Linux threads are tasks), so call `apply` from the loop's thread after the
helper threads are started: they keep the normal policy and run on any CPU.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import logging
import os
import struct
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from rtctl.config.daemon import RtSettings  # the `daemon:` section's OS settings

log = logging.getLogger("rtctl.rt")

MCL_CURRENT, MCL_FUTURE = 1, 2
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"  # PM QoS: held while the file stays open


@dataclass
class RtState:
    """What `apply` changed, so `restore` can undo it; `messages` says what happened to each."""

    applied: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    _policy: tuple[int, Any] | None = None
    _affinity: set[int] | None = None
    _locked: bool = False
    _qos_fd: int | None = None
    _gc: tuple[bool, bool] | None = None     # (was enabled, froze)


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def apply(settings: RtSettings, *, osmod: ModuleType | Any = os, libc: Any = None,
          label: str = "real-time") -> RtState:
    """Apply the settings to the calling thread / process; never raises. `label` heads the
    log lines."""
    st = RtState()

    def failed(what: str, exc: BaseException | str) -> None:
        msg = f"{label}: {what}: not applied ({exc}); carrying on without it"
        st.failed.append(msg)
        log.warning("%s", msg)

    if settings.sched_fifo_priority:
        try:
            prev = (osmod.sched_getscheduler(0), osmod.sched_getparam(0))
            osmod.sched_setscheduler(0, osmod.SCHED_FIFO, osmod.sched_param(settings.sched_fifo_priority))
            st._policy = prev
            st.applied.append(f"SCHED_FIFO priority {settings.sched_fifo_priority}")
        except (OSError, AttributeError) as exc:
            failed(f"SCHED_FIFO priority {settings.sched_fifo_priority}", exc)
    if settings.cpu_affinity:
        try:
            prev_cpus = set(osmod.sched_getaffinity(0))
            osmod.sched_setaffinity(0, set(settings.cpu_affinity))
            st._affinity = prev_cpus
            st.applied.append(f"CPU affinity {sorted(settings.cpu_affinity)}")
        except (OSError, AttributeError, ValueError) as exc:
            failed(f"CPU affinity {list(settings.cpu_affinity)}", exc)
    if settings.mlockall:
        try:
            lib = libc if libc is not None else _libc()
            if lib.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                errno = ctypes.get_errno()
                raise OSError(errno, os.strerror(errno))
            st._locked = True
            st.applied.append("mlockall")
        except (OSError, AttributeError) as exc:
            failed("mlockall", exc)
    if settings.cpu_dma_latency_us is not None:
        what = f"cpu_dma_latency {settings.cpu_dma_latency_us} us"
        try:
            fd = osmod.open(CPU_DMA_LATENCY, osmod.O_WRONLY)
            try:
                osmod.write(fd, struct.pack("i", settings.cpu_dma_latency_us))
            except OSError:
                osmod.close(fd)
                raise
            st._qos_fd = fd
            st.applied.append(what)
        except (OSError, AttributeError) as exc:
            failed(what, exc)
    if settings.gc_freeze:
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        st._gc = (was_enabled, True)
        st.applied.append("gc frozen and off")
    for msg in st.applied:
        log.info("%s: %s", label, msg)
    return st


def restore(st: RtState, *, osmod: ModuleType | Any = os, libc: Any = None) -> None:
    """Undo what `apply` changed (best effort, never raises)."""
    if st._gc is not None:
        was_enabled, _ = st._gc
        gc.unfreeze()
        if was_enabled:
            gc.enable()
        st._gc = None
    if st._qos_fd is not None:
        try:
            osmod.close(st._qos_fd)
        except OSError:
            pass
        st._qos_fd = None
    if st._locked:
        try:
            (libc if libc is not None else _libc()).munlockall()
        except (OSError, AttributeError):
            pass
        st._locked = False
    if st._affinity is not None:
        try:
            osmod.sched_setaffinity(0, st._affinity)
        except OSError:
            pass
        st._affinity = None
    if st._policy is not None:
        try:
            osmod.sched_setscheduler(0, st._policy[0], st._policy[1])
        except OSError:
            pass
        st._policy = None


def helper_priority(settings: RtSettings) -> int:
    """The SCHED_FIFO priority of the loop's helper threads: one below the loop's (0: off)."""
    p = settings.sched_fifo_priority
    return max(1, p - 1) if p else 0


@contextlib.contextmanager
def helper_threads(settings: RtSettings) -> Iterator[None]:
    """Threads started in the body inherit SCHED_FIFO one below the loop's priority.

    The loop shares the interpreter lock with its helpers (telemetry writer, housekeeping,
    control socket). A SCHED_OTHER helper preempted by an ordinary process while it holds
    the lock stalls a SCHED_FIFO loop for a scheduler slice (priority inversion through the
    lock): beside two CPU-bound processes the loop missed 18 % of its deadlines so. Above
    ordinary processes, a helper holding the lock runs on and hands it to the loop within the
    switch interval; below the loop, it never preempts it. Off (no change) when the loop's
    priority is 0; refused (no CAP_SYS_NICE): a warning, and the helpers run as they were.
    """
    prio = helper_priority(settings)
    st = apply(RtSettings(sched_fifo_priority=prio, gc_freeze=False), label="helper threads") if prio else None
    try:
        yield
    finally:
        if st is not None:
            restore(st)


@contextlib.contextmanager
def loop_thread(settings: RtSettings, switch_interval_s: float) -> Iterator[RtState]:
    """Run the body as the daemon runs its loop: the interpreter's switch interval shortened
    (a helper thread waiting for the interpreter lock takes it from the loop after this long,
    and gives it back as soon; Python's default is 5 ms, ten loop periods at 2 kHz) and
    `apply(settings)` (the collector frozen and off by default: a full collection of a large
    process takes milliseconds), both undone on exit. Call from the loop's thread after any
    helper threads are started."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    st = apply(settings)
    try:
        yield st
    finally:
        restore(st)
        sys.setswitchinterval(previous)
