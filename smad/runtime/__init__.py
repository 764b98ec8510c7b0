"""Clocks, acquisition thread, control loop, supervisor and recorder of the wall-clock daemon."""
