# rtctl configuration: the USV water-jet test bed behind the DSP board on a serial link.
# Everything but `driver:` comes from testbed.yaml (`extends:`); docs/protocol.md explains each key.
#   virtual DSP:  rtctl dsp --config serial-dsp.yaml --transport serial --port pty
#                 then set `port:` below (or pass --port) to the path it prints.
extends: testbed.yaml

driver:
  type: serial
  port: /dev/ttyUSB0                 # device path or pyserial URL (socket://host:port, loop://)
  baud: 921600                       # 1 kHz needs >= 460800: 13 B feedback + 11 B command per ms
  low_latency: true                  # ASYNC_LOW_LATENCY where the port supports it
  write_timeout_s: 0.01              # URL ports only; device ports never block on write
  handshake: true                    # ask version + encoder resolution on open
  open_timeout_s: 1.0
  position_offset_mm: 0.0            # position = counts * resolution + offset
  # resolution_mm: 0.01              # if given, must equal the DSP's read-back value
