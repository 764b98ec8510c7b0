"""Emulated electronics (Appendix A): bridge, amplifiers, ADC, thermocouple conditioner, encoder,
MOSFET switching transient, supply ripple/droop and noise."""
