# rtctl configuration: the USV water-jet test bed behind the DSP board on CAN.
# Everything but `driver:` comes from testbed.yaml (`extends:`); docs/protocol.md explains each key.
#   virtual DSP on slcan:  rtctl dsp --config can-dsp.yaml --transport slcan --port pty
#   real board:            interface: socketcan, channel: can0 (or pcan, kvaser, ...)
extends: testbed.yaml

driver:
  type: can
  interface: slcan                   # any python-can interface: socketcan, pcan, kvaser, slcan, virtual
  channel: /dev/ttyACM0              # slcan: serial port of the adapter; socketcan: can0
  bitrate: 1000000                   # 1 Mbit/s: a FEEDBACK and a COMMAND frame per ms use ~25 % of the bus
  node_id: 1                         # can_id = node_id << 5 | cmd_id (ODrive style)
  kernel_filter: false               # true: python-can filters by node (socketcan on a shared bus)
  handshake: true                    # ask version + encoder resolution on open
  open_timeout_s: 1.0
  position_offset_mm: 0.0
