"""Simulated-time execution: the emulated board (plant + chain + PWM) and the closed loop."""
