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
    # time.monotonic() when the device's newest heartbeat arrived: -inf before the first, NaN
    # for a device that sends none (the simulated one); the safety checks judge its age.
    heartbeat_rx_s: float = float("nan")
    # A simulated device's truth at this sample, for the record beside the measurement: the
    # true piston position (m) and the disturbance force held over the period it starts (N);
    # NaN on a real rig.
    true_position_m: float = float("nan")
    force_n: float = float("nan")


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
    feedback: Feedback   # the object read() returns, kept up to date by the driver

    def start_disturbance(self, params: object, t0_s: float) -> None:
        """Start a scenario's water-flow force (rtctl.core.params.DisturbanceParams) from
        device time `t0_s`: the simulated device does; a real rig has its own water."""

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
