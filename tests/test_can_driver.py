"""The CAN driver: python-can's virtual bus (DSP loop in a thread) and slcan on a pty (subprocess)."""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from rtctl.drivers.wire import can_codec, protocol
from rtctl.drivers.base import DriverInitError
from rtctl.drivers.wire.protocol import FAULT_WATCHDOG
from rtctl.drivers.backends.can_driver import CanDriver
from rtctl.drivers.registry import make_driver
from rtctl.hil.dsp import cli as vdsp
from support.dsp import DspProcess, spin, spin_until

NODE = 5
_channels = itertools.count()


@pytest.fixture()
def channel(testbed_config):
    """A virtual CAN channel with the DSP loop running in a thread of this process."""
    name = f"rtctl-test-{next(_channels)}"
    link = vdsp.CanLink("virtual", name, None, NODE)
    core = vdsp.DspCore(testbed_config.plant, testbed_config.encoder,
                        vdsp.DspSettings(node_id=NODE, watchdog_s=0.25, x0_m=0.03), link.send)
    stop = threading.Event()
    th = threading.Thread(target=vdsp.run, args=(core, link, stop), daemon=True)
    th.start()
    yield name, core
    stop.set()
    th.join(5)
    link.close()


def test_virtual_bus_round_trip(channel):
    name, core = channel
    with make_driver("can", interface="virtual", channel=name, node_id=NODE) as d:
        assert d.version[0] == protocol.PROTOCOL_VERSION
        spin(d, 20, 0.0, enable=False)
        x0 = d.read().position_m
        assert x0 == pytest.approx(0.03, abs=2e-5)
        assert spin_until(d, lambda: d.read().position_m > x0 + 1e-3, 0.004)
        assert spin_until(d, lambda: d.device_state == protocol.STATE_ENABLED, 0.004)
        fb = d.read()
        assert 0.0 <= fb.age_s < 0.5 and 0 < d.rtt_s < 0.5
        st = d.status()
        assert st.decode_errors == 0 and st.extra["feedback_lost"] == 0
        d.write(0.0, False)


def test_sent_frame_decodes_with_cantools_to_the_same_values(channel):
    name, _ = channel
    import cantools

    db = cantools.database.load_string(can_codec.dbc_text(NODE), database_format="dbc")  # `rtctl dbc --node-id 5`
    with can.Bus(interface="virtual", channel=name) as sniffer, \
            CanDriver("virtual", name, node_id=NODE) as d:
        while sniffer.recv(0.0) is not None:      # the handshake's requests
            pass
        d.write(0.0123457, True)
        d.write(-0.0001, False)
        got = []
        end = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < end:
            m = sniffer.recv(0.1)
            if m is not None and m.arbitration_id == protocol.can_id(NODE, protocol.CMD_COMMAND):
                got.append(m)
    assert len(got) == 2
    assert got[0].arbitration_id == NODE << 5 | protocol.CMD_COMMAND and not got[0].is_extended_id
    v0 = db.decode_message(got[0].arbitration_id, got[0].data)
    v1 = db.decode_message(got[1].arbitration_id, got[1].data)
    assert (v0["current"], v0["enable"]) == (pytest.approx(0.0123457, abs=1e-9), 1)
    assert (v1["current"], v1["enable"]) == (pytest.approx(-0.0001, abs=1e-9), 0)
    assert v1["seq"] == (v0["seq"] + 1) % 256


def test_watchdog_seen_by_the_driver_and_cleared_by_an_enable_edge(channel):
    name, core = channel
    with CanDriver("virtual", name, node_id=NODE) as d:
        assert spin_until(d, lambda: d.device_state == protocol.STATE_ENABLED, 0.001)
        end = time.monotonic() + 3.0                   # the host stalls: no commands
        while not d.read().device_faults & FAULT_WATCHDOG and time.monotonic() < end:
            time.sleep(0.005)
        assert d.feedback.device_faults & FAULT_WATCHDOG
        spin(d, 150, 0.001)                            # enable=1 alone does not re-arm
        assert core.device.state == protocol.STATE_SAFE_FAULT and d.device_state == protocol.STATE_SAFE_FAULT
        spin(d, 5, 0.0, enable=False)
        assert spin_until(d, lambda: d.device_state == protocol.STATE_ENABLED, 0.001)
        assert not d.feedback.device_faults & FAULT_WATCHDOG
        assert d.status().extra["device_watchdog_trips"] == 1


def test_other_nodes_and_malformed_frames(channel):
    name, _ = channel
    with can.Bus(interface="virtual", channel=name) as other, \
            CanDriver("virtual", name, node_id=NODE) as d:
        spin(d, 10, 0.0, enable=False)
        foreign = protocol.FEEDBACK.encode(position=99999, seq=0)
        other.send(can.Message(arbitration_id=protocol.can_id(NODE + 1, protocol.CMD_FEEDBACK),
                               is_extended_id=False, data=foreign))
        other.send(can.Message(arbitration_id=protocol.can_id(NODE, protocol.CMD_FEEDBACK),
                               is_extended_id=False, data=b"\x01\x02"))
        time.sleep(0.01)
        fb = d.read()
        st = d.status()
        assert fb.position_m == pytest.approx(0.03, abs=2e-5)
        assert st.extra["foreign_frames"] >= 1 and st.decode_errors == 1


def test_a_second_host_commanding_the_same_node_is_a_link_fault(channel):
    """Issue 22 row 16: another host's COMMAND frames to this node (two masters on one valve: the
    DSP applies whichever came last) were only counted. Now the read fails, naming them, and the
    loop latches a link fault with the valve safe; commands to other nodes stay harmless."""
    from rtctl.drivers.base import DriverIOError

    name, _ = channel
    with can.Bus(interface="virtual", channel=name) as other, \
            CanDriver("virtual", name, node_id=NODE) as d:
        spin(d, 10, 0.0, enable=False)
        cmd = bytearray(protocol.COMMAND.length)
        protocol.pack_command(cmd, 0, 77, True, 0.005)
        other.send(can.Message(arbitration_id=protocol.can_id(NODE + 1, protocol.CMD_COMMAND),
                               is_extended_id=False, data=bytes(cmd)))
        time.sleep(0.01)
        d.read()                                   # another node's command: not ours to judge
        assert d.status().extra["rival_commands"] == 0
        other.send(can.Message(arbitration_id=protocol.can_id(NODE, protocol.CMD_COMMAND),
                               is_extended_id=False, data=bytes(cmd)))
        time.sleep(0.01)
        with pytest.raises(DriverIOError, match="another host sends COMMAND frames to this device"):
            d.read()
        assert d.status().extra["rival_commands"] == 1


def test_open_errors_are_one_line_driver_init_errors():
    with pytest.raises(DriverInitError) as exc:
        CanDriver("no-such-interface", "x").open()
    assert "cannot open" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(DriverInitError, match="unknown option"):
        CanDriver("virtual", "x", bogus=1)
    with pytest.raises(DriverInitError, match="node_id"):
        CanDriver("virtual", "x", node_id=64)
    with pytest.raises(DriverInitError, match="no answer"):
        CanDriver("virtual", "nobody-here", open_timeout_s=0.1).open()


def test_slcan_on_a_pty_to_the_dsp_process():
    with DspProcess("--transport", "slcan", "--port", "pty", "--initial-position-mm", "30", "--node-id", "3",
                    "--watchdog-ms", "2000") as p, \
            make_driver("can", interface="slcan", channel=p.port, bitrate=500000, node_id=3,
                        bus_sleep_after_open=0) as d:
        spin(d, 20, 0.0, enable=False)
        x0 = d.read().position_m
        assert x0 == pytest.approx(0.03, abs=2e-5)
        assert spin_until(d, lambda: d.read().position_m > x0 + 1e-3, 0.004)
        assert spin_until(d, lambda: d.device_state == protocol.STATE_ENABLED, 0.004)
        assert d.status().decode_errors == 0
        d.write(0.0, False)
