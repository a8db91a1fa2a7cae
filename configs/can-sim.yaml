# rtctl configuration: the test bed behind the virtual DSP on a simulated CAN bus between two
# processes of one machine (python-can's udp_multicast: CAN frames as UDP multicast datagrams, no
# root, no kernel module). Everything but `driver:` comes from testbed.yaml (`extends:`).
#   virtual DSP:  rtctl dsp --config can-sim.yaml --transport can
#   host:         rtctl run --config can-sim.yaml
# python-can's `virtual` bus works within one process only; on Linux with root, a vcan interface
# (`ip link add dev vcan0 type vcan; ip link set vcan0 up`) with `interface: socketcan`,
# `channel: vcan0` does the same through the kernel. For the real bus use can-dsp.yaml.
extends: testbed.yaml

driver:
  type: can
  interface: udp_multicast           # python-can >= 4.2; loopback of the multicast group on this host
  channel: 239.74.163.2              # the multicast group (IPv4, organisation-local scope 239/8)
  node_id: 1                         # can_id = node_id << 5 | cmd_id (ODrive style)
  handshake: true                    # ask version + encoder resolution on open
  open_timeout_s: 1.0
  position_offset_mm: 0.0
