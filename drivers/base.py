"""The driver interface every transport implements, and its error hierarchy."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field


class DriverError(Exception):
    """Base of every error a driver raises."""


class DriverInitError(DriverError):
    """The transport could not be opened or configured."""


class DriverIOError(DriverError):
    """The link failed while running (device unplugged, EIO, bus off)."""


class ProtocolError(DriverError):
    """A frame could not be decoded (bad CRC, bad length, unknown id)."""


@dataclass(slots=True)
class Feedback:
    """Newest encoder feedback; mutated in place by the driver each cycle."""

    position_m: float = float("nan")
    seq: int = -1                 # device sequence number of the frame
    device_time_s: float = 0.0    # device time of the sample; the loop steps the controllers by its
                                  # increments (none when it repeats), so every driver must stamp it
    age_s: float = float("inf")   # host time since the frame arrived
    device_faults: int = 0
    fresh: bool = False           # a new frame arrived since the previous read()


@dataclass(frozen=True, slots=True)
class DriverCapabilities:
    """What a driver class offers beyond open / read / write / close / status (declared, not probed).

    `heartbeat`: the device sends heartbeats and `heartbeat_rx_s` (time.monotonic of the newest,
    -inf before any) says when the last one arrived; the safety checks trip when it is too old.
    `lockstep`: the device advances one loop period per command, in step with a simulated clock
    (the loop may run faster than real time). `truth`: `truth()` returns the true position (m)
    and the disturbance force (N) of a simulated plant, for the record beside the measurement.
    `disturbance`: the driver simulates the water-flow force too, and `start_disturbance(params,
    t0_s)` starts a scenario's from device time `t0_s` (a real rig has its own water).
    """

    heartbeat: bool = False
    lockstep: bool = False
    truth: bool = False
    disturbance: bool = False


@dataclass(slots=True)
class DriverStatus:
    """Counters a driver keeps for the supervisor and `rtctl ctl status`."""

    name: str = ""
    open: bool = False
    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    decode_errors: int = 0
    last_error: str = ""
    extra: dict[str, float] = field(default_factory=dict)


class Driver(ABC):
    """open / read feedback / write valve current / close, and a status."""

    # Option name -> (lowest, highest) for the numeric options of the config's `driver:`
    # section; rtctl.drivers.registry.check_options checks them, and the names and types
    # against __init__, without opening anything.
    OPTION_RANGES: dict[str, tuple[float, float]] = {}
    # The __init__ arguments the run gives, never the `driver:` section (rtctl.drivers.registry:
    # `make_driver`'s `run`): a simulated device's world, from the config's other sections.
    RUN_OPTIONS: frozenset[str] = frozenset()

    name: str = "driver"
    capabilities: DriverCapabilities = DriverCapabilities()   # each driver class declares its own
    feedback: Feedback   # the object read() returns, kept up to date by the driver

    @abstractmethod
    def open(self) -> None:
        """Open the transport; raises DriverInitError."""

    @abstractmethod
    def read(self) -> Feedback:
        """Non-blocking: newest feedback (the same object each call); raises DriverIOError."""

    @abstractmethod
    def write(self, current_a: float, enable: bool) -> None:
        """Send the valve-current command; raises DriverIOError."""

    @abstractmethod
    def close(self) -> None:
        """Release the transport; never raises."""

    @abstractmethod
    def status(self) -> DriverStatus:
        """Counters and state of the link."""

    def __enter__(self) -> "Driver":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
