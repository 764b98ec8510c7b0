# Bench profile: a DAQ/PWM board on a serial link (USB CDC or UART), protocol v1.
#   smad run --config config/serial.yaml            (a real board on /dev/ttyACM0)
#   smad mockboard --transport serial               (prints the pty; then --set board.serial.port=/dev/pts/N)
board:
  backend: serial
runtime:
  rt_priority: 50        # the unit grants CAP_SYS_NICE; without it this degrades to normal scheduling
