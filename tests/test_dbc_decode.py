"""The shipped DBC decodes a logged run as it is: the commands docs/protocol.md gives.

A real run (the CAN driver in a closed loop against the virtual DSP on python-can's virtual
bus) is recorded with python-can's logger in the candump log format that
`python -m can.logger -f run.log` writes, then `cantools decode configs/rtctl.dbc < run.log`
runs on it with no extra flag: every frame decodes, to the values the loop sent.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading

import can
import numpy as np
import pytest

from conftest import CONFIGS, build_controller
from rtctl.runtime.clock import MonotonicClock
from rtctl.config import load_config
from rtctl.drivers.wire import can_codec, protocol
from rtctl.drivers.registry import make_driver
from rtctl.hil.dsp import cli as vdsp
from rtctl.runtime.loop import ControlLoop
from rtctl.reference import MinSnapStep
from rtctl.telemetry.records import ArrayRecorder

CHANNEL = "vcan0"   # a virtual bus named like the socketcan interface the docs use
DURATION_S = 0.6


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    cfg = load_config(CONFIGS / "can-dsp.yaml")
    node = cfg.driver.options["node_id"]
    period = cfg.loop.period_s
    link = vdsp.CanLink("virtual", CHANNEL, None, node)
    core = vdsp.DspCore(cfg.plant, cfg.encoder, vdsp.DspSettings(node_id=node, watchdog_s=0.5, x0_m=0.03,
                                                                 feedback_rate_hz=cfg.loop.rate_hz), link.send)
    stop = threading.Event()
    dsp = threading.Thread(target=vdsp.run, args=(core, link, stop), daemon=True)
    path = tmp_path_factory.mktemp("can") / "run.log"
    sniffer = can.Bus(interface="virtual", channel=CHANNEL, receive_own_messages=False)
    writer = can.Logger(str(path))            # what `python -m can.logger -f run.log` uses
    notifier = can.Notifier(sniffer, [writer])
    dsp.start()
    try:
        with make_driver("can", interface="virtual", channel=CHANNEL, node_id=node) as drv:
            ctl = build_controller("pid", cfg, period)
            rec = ArrayRecorder(int(DURATION_S / period) + 1, ctl.term_names)
            loop = ControlLoop(drv, ctl, MinSnapStep(0.03, 0.035, 0.1, 0.3), MonotonicClock(), period_s=period,
                               limits=cfg.limits, recorder=rec)
            loop.run(DURATION_S)
    finally:
        stop.set()
        dsp.join(5)
        notifier.stop()
        writer.stop()
        sniffer.shutdown()
        link.close()
    return path, rec, node


def test_shipped_dbc_is_the_node_of_the_shipped_configs():
    db = can_codec.load_dbc()
    node = load_config(CONFIGS / "can-dsp.yaml").driver.options["node_id"]
    assert node == protocol.DEFAULT_NODE_ID == vdsp.DspSettings().node_id
    assert {m.frame_id for m in db.messages} == {protocol.can_id(node, m.cmd_id) for m in protocol.MESSAGES}


def test_cantools_decode_reads_every_frame_of_a_logged_run(logged_run):
    path, rec, _ = logged_run
    frames = [line for line in path.read_text().splitlines() if line.strip()]
    assert len(frames) > 2 * rec.count * 0.8   # a command and a feedback frame per cycle
    # as docs/protocol.md writes it, no flag: each frame's line ends in " ::", its message follows
    plain = subprocess.run([sys.executable, "-m", "cantools", "decode", str(can_codec.DBC_PATH)],
                           stdin=path.open(), capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0, plain.stderr
    heads = [line for line in plain.stdout.splitlines() if line.startswith("(")]
    assert len(heads) == len(frames) and all(line.endswith(" ::") for line in heads), \
        [line for line in heads if not line.endswith(" ::")][:3]
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(can_codec.DBC_PATH)],
                          stdin=path.open(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout.splitlines()
    assert len(out) == len(frames)
    undecoded = [line for line in out if not re.search(r" :: [A-Z_]+\(", line)]   # e.g. "Unknown frame id"
    assert undecoded == [], undecoded[:3]
    names = {line.split(" :: ")[1].split("(")[0] for line in out}
    assert {"COMMAND", "FEEDBACK", "HEARTBEAT"} <= names
    # the decoded commands are the currents the loop sent, in order
    sent = [float(m.group(1)) for line in out if (m := re.search(r"COMMAND\(.*current: ([-0-9.e]+) A", line))]
    u = rec.column("u_a")
    start = next(i for i in range(len(sent)) if abs(sent[i] - u[0]) <= 1e-9 and
                 np.allclose(sent[i:i + 5], u[:5], atol=1e-9))
    assert np.allclose(sent[start:start + len(u)], u, atol=1e-9)


def test_a_dbc_for_another_node_from_the_cli(tmp_path):
    out = tmp_path / "node5.dbc"
    proc = subprocess.run([sys.executable, "-m", "rtctl", "dbc", "--node-id", "5", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    import cantools

    db = cantools.database.load_file(str(out))
    assert db.get_message_by_name("FEEDBACK").frame_id == 5 << 5 | protocol.CMD_FEEDBACK
    for bad in ("64", "-1"):
        proc = subprocess.run([sys.executable, "-m", "rtctl", "dbc", "--node-id", bad],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    proc = subprocess.run([sys.executable, "-m", "rtctl", "dbc", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "exists" in proc.stderr
