# The CAN profile against `smad mockboard --transport can` on this machine: python-can's
# udp_multicast bus on loopback stands in for the CAN adapter (no kernel CAN needed).
#   smad mockboard --transport can --config config/can-mock.yaml
#   smad run --config config/can-mock.yaml
board:
  backend: can
  can:
    interface: udp_multicast
    channel: 239.74.163.2
rates:
  control_lead_ms: 8.0
