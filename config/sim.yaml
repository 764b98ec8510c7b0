# Simulation profile: a quiet chamber (no fan turbulence) for studying the controller's own
# behaviour without the convection disturbance; trials stay deterministic per seed.
plant:
  convection_noise:
    relative_std: 0.0
