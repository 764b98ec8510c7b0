"""smad: real-time hardware-in-the-loop controller daemon for SMA toggle actuators."""

__version__ = "0.1.0"
