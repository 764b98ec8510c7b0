"""System identification (thesis 5.3, 5.4, A.2.2.1): plans that record identification trials, the
fits that turn those recordings into a calibration, and `apply`, which turns a calibration into the
controller's model (config overlay + Ψ/f/g tables + model hash)."""
