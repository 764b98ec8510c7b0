"""Data processor (A.2.2): resistance from V_d/V_s, ON-window averaging, rate conversion, PWM."""
