"""Fault injection in the virtual DSP (rtctl.hil.plant.faults), for tests and demonstrations:
the link faults here, the device-side ones handed to the DSP's device core (rtctl.hil.plant.device)."""

from __future__ import annotations

import math
import random
import time
from collections.abc import Sequence

from rtctl.drivers.wire import protocol
from rtctl.hil.plant.faults import (CORRUPT, DSP_STALL, HOST_FAULTS, LINK_LOSS, RX_DROP, TX_DROP, FaultSchedule,
                                  FaultSpec, flip_bits)
from rtctl.hil.dsp.ports import BytePort
from rtctl.hil.dsp.runner import DspCore, Link

# A stall of unlimited duration stops the DSP for this long (the run is over by then).
ENDLESS_STALL_S = 3600.0


class _Discard:
    """Stands in for the core while incoming frames are lost."""

    def receive(self, *args: object) -> None:
        pass

    def rx_error(self, n: int = 1) -> None:
        pass


class NoisyPort:
    """A byte port that flips 1-3 bits of each chunk while `active` (line noise)."""

    def __init__(self, port: BytePort, rng: random.Random) -> None:
        self.port = port
        self.rng = rng
        self.active = False

    def _noise(self, data: bytes) -> bytes:
        return flip_bits(data, self.rng) if self.active and data else data

    def read(self) -> bytes:
        return self._noise(self.port.read())

    def write(self, data: bytes) -> None:
        self.port.write(self._noise(data))

    def close(self) -> None:
        self.port.close()


class FaultyLink:
    """A link with the faults of a `rtctl.hil.plant.faults` schedule, timed from the DSP's first enable.

    Cycle 0 is the DSP period in which the host first enabled the valve, so a spec's
    SECONDS count from the start of control. rx-drop / tx-drop lose the frames to / from
    the host (host's view: rx = feedback it receives); corrupt flips 1-3 bits per chunk
    on a serial or slcan line (a CAN controller drops a frame with a bad CRC, so on a CAN
    bus it loses the frame instead); link-loss closes the port (the host sees EIO) for good;
    dsp-stall stops the whole DSP loop for DURATION (nothing of the device runs meanwhile).
    stale, freeze, jump, nan, clock-freeze, clock-rewind and valve-stuck are the device core's
    and its servo's (rtctl.hil.plant.device, .servo). `overrun`, `sign-error` and
    `observer-divergence` are host-side faults and are refused here.
    """

    def __init__(self, link: Link, core: DspCore, specs: Sequence[FaultSpec], seed: int = 0) -> None:
        for spec in specs:
            if spec.name == "overrun":
                raise ValueError(f"fault {spec}: an overrun is a host-side fault; inject it in the host")
            if spec.bit & HOST_FAULTS:
                raise ValueError(f"fault {spec}: {spec.name} is a host-side fault; inject it in the "
                                 f"host (rtctl hil --inject)")
        self.link = link
        self.core = core
        self.kind = link.kind
        self.path = link.path
        self.schedule = FaultSchedule(specs, core.period_s)
        self.rng = random.Random(seed)
        self.noisy: NoisyPort | None = None
        port = getattr(link, "port", None)
        if port is not None:
            self.noisy = NoisyPort(port, self.rng)
            link.port = self.noisy    # type: ignore[attr-defined]
        self._base = -1
        self._dead = False
        self._discard = _Discard()

    def _step(self, now_s: float) -> int:
        core = self.core
        if self._base < 0:
            if core.device.state != protocol.STATE_ENABLED:
                return 0
            self._base = round(core.uptime_s / core.period_s)
        sched = self.schedule
        old = sched.mask
        mask = sched.step(round(core.uptime_s / core.period_s) - self._base)
        for e in sched.events:
            if sched.rising & e.bit and e.applied_cycle == sched.cycle:
                core.on_event(f"event=inject fault={e.spec.name} cycle={sched.cycle} t_mono={now_s:.6f}")
        ended = old & ~mask
        if ended:
            core.on_event(f"event=inject_end mask={ended} cycle={sched.cycle} t_mono={now_s:.6f}")
        core.device.inject(mask)
        if self.noisy is not None:
            self.noisy.active = bool(mask & CORRUPT)
        if sched.rising & LINK_LOSS and not self._dead:
            self._dead = True
            self.link.close()
        if sched.rising & DSP_STALL:
            stall_s = sched.duration_s(DSP_STALL)
            time.sleep(stall_s if math.isfinite(stall_s) else ENDLESS_STALL_S)
        return mask

    def poll(self, core: DspCore, now_s: float) -> None:
        mask = self._step(now_s)
        if mask & DSP_STALL:
            now_s = time.monotonic()    # after the stall: frames are taken at the time they are
        if self._dead:
            return
        if mask & TX_DROP or (mask & CORRUPT and self.noisy is None):
            self.link.poll(self._discard, now_s)     # type: ignore[arg-type]
        else:
            self.link.poll(core, now_s)

    def send(self, cmd_id: int, payload: bytes) -> None:
        mask = self.schedule.mask
        if self._dead or mask & RX_DROP or (mask & CORRUPT and self.noisy is None):
            return
        self.link.send(cmd_id, payload)

    def close(self) -> None:
        if not self._dead:
            self._dead = True
            self.link.close()
