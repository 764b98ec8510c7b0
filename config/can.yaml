# Bench profile: a DAQ/PWM board on classic CAN at 1 Mbit/s, protocol v1 (firmware_proto/smad.dbc).
# A 16-sample block of the stream can finish 38.5 ms into a PWM period on a loaded bus, so the
# controller runs 8 ms before the next period (R then averages the first 32 ms: duties <= 80 %).
board:
  backend: can
rates:
  control_lead_ms: 8.0
runtime:
  rt_priority: 50
