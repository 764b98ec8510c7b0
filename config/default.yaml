# smad defaults: the thesis bench (Chapter 4, Tables 5.3/5.5, Appendix A).
# Every key carries its unit in its name. Override with --config FILE (merged over this file)
# and --set dotted.key=value. Unknown keys are errors.

# ---------------------------------------------------------------- the true plant (simulation only)
plant:
  wire:
    length_m: 0.283            # Flexinol 0.010" wire, 28.3 cm (4.1)
    diameter_m: 0.000254
    density_kg_m3: 6450.0      # Table 5.3
    specific_heat_j_kgc: 465.2
  convection_h_w_m2c: 131.0    # 5.3.1
  convection_noise:            # h(t) = h * (1 + coloured noise): fan turbulence (7.5.1.1)
    relative_std: 0.04
    correlation_time_s: 1.5
  latent_heat_j_kg: 0.0        # 0 = the thesis's constant-C model; Flexinol is 12..24 kJ/kg
  phase:                       # (5.12)/(5.13), sign as DESIGN.md section 5
    a_per_c: 0.07268
    b_c_per_mpa: 0.1932
    c_c: 101.77
    cooling_shift_c: 35.0      # A->M curve lies this far below M->A (major-loop hysteresis)
  resistance:                  # Table 5.5, for the reference wire below
    reference_length_m: 0.283
    reference_diameter_m: 0.000254
    r0m_ohm: 5.08
    t0m_c: 0.0
    r0a_ohm: 4.82
    t0a_c: 225.0
    drm_dt_ohm_c: 0.00614
    dra_dt_ohm_c: 0.000802
    drm_dstress_ohm_mpa: 0.000821
    dra_dstress_ohm_mpa: 0.000390
  strain:                      # strain relative to the fully actuated wire at the same stress
    martensite_strain_pct: 3.447          # transformation strain at 0 MPa, calibrated to 7.5.2.1
    martensite_strain_pct_per_mpa: 0.00182
    austenite_modulus_gpa: 42.2           # gives the 0.417 % of Fig. 7.30 between 101 and 277 MPa
  load:
    cage_mass_kg: 0.06985      # 0.154 lb (7.3)
    added_mass_kg: 0.9072      # 2 lb -> 189 MPa
    change_duration_s: 1.0     # weights added/removed over about one second (6.3.2.2)
  initial_temp_c: .nan         # NaN: the wire starts at ambient

# ---------------------------------------------------------------- the environment (simulation only)
environment:
  chamber:
    setpoint_c: 20.0
    hysteresis_c: 2.5          # OMEGA CN7800 bang-bang band, +-2.5 C (4.1)
    cycle_period_s: 240.0      # one full bang-bang cycle
    extreme_setpoints_static: true   # at -30 and 40 C the band is not exercised (7.5.1.1)
  door:                        # condition B/C: fridge door openings (7.3)
    rate_limit_c_s: 1.5
    open_temp_c: 15.0
    closed_temp_c: -25.0
    open_time_constant_s: 8.0
  thermocouple_staircase_c: 0.0    # 0 = off; else the 7.2 artefact's step height
  room_temp_c: 20.0

# ---------------------------------------------------------------- emulated electronics (A.1)
chain:
  supply_v: 10.5               # A.1.3.1
  supply_source_ohm: 0.08      # droop under load
  supply_ripple_v: 0.02        # peak, at ripple_hz
  supply_ripple_hz: 120.0
  bridge:                      # the real resistors (A.1.1.2)
    r_o_ohm: 0.0366
    r_sm_ohm: 26100.0
    r_om_ohm: 230.0
  vd_amp_gain: 220.0
  vd_divider_ratio: 0.7930     # 1.8k/(1.8k+470)
  vd_rail_v: 12.0
  vd_noise_v: 0.0000015        # input-referred, per sample
  vs_divider_ratio: 0.5
  vs_noise_v: 0.001            # at the ADC, per sample
  adc:
    range_v: 10.0
    bits: 16
    gain_error: 1.01           # reads 1.01 x the true voltage (Table A.1)
  thermocouple:
    offset_c: 40.0             # V = (T + 40)/40 (A.3)
    c_per_v: 40.0
    noise_c: 0.05
  encoder_counts_per_mm: 72.0  # A.7
  mosfet:
    transient_samples: 2       # first ON samples corrupted (Fig. A.14)
    transient_vs_sag: 0.35     # fraction V_s sags on the first ON sample
    transient_vd_kick_v: 0.004 # V_d overshoot on the first ON sample (before the amplifier)

# ---------------------------------------------------------------- the data processor (A.2.2)
processing:
  resistance_method: bridge    # bridge (exact inversion) | polynomial (A.5)
  polynomial: [50919.2, 368.1, 4.4734]   # p1, p2, p3 of (A.6), used when method = polynomial
  bridge:                      # the processor's belief of the bridge resistors
    r_o_ohm: 0.0366
    r_sm_ohm: 26100.0
    r_om_ohm: 230.0
  vd_gain: 174.46              # 220 x 0.7930
  vs_gain: 0.5
  adc_gain_correction: 1.01
  drop_on_samples: 2

# ---------------------------------------------------------------- rates and PWM (A.2.1)
rates:
  sample_hz: 5000
  pwm_hz: 25
  duty_resolution: 0.005
  min_duty: 0.015
  dither: true
  control_lead_ms: 4.0         # the controller runs this long before the next period starts

# ---------------------------------------------------------------- the controller
controller:
  name: priming                # priming | no-priming | probing-half | probing-minus | probing-bangbang
  model:                       # the controller's model of the wire (may differ from plant.*)
    wire:
      length_m: 0.283
      diameter_m: 0.000254
      density_kg_m3: 6450.0
      specific_heat_j_kgc: 465.2
    convection_h_w_m2c: 131.0
    phase:
      a_per_c: 0.07268
      b_c_per_mpa: 0.1932
      c_c: 101.77
    resistance:
      reference_length_m: 0.283
      reference_diameter_m: 0.000254
      r0m_ohm: 5.08
      t0m_c: 0.0
      r0a_ohm: 4.82
      t0a_c: 225.0
      drm_dt_ohm_c: 0.00614
      dra_dt_ohm_c: 0.000802
      drm_dstress_ohm_mpa: 0.000821
      dra_dstress_ohm_mpa: 0.000390
  k_e: 8.0                     # inner-loop error gain (6.3.1)
  t_buffer_c: 5.0              # (6.10)
  preheat_rate_c_s: 80.0
  actuation_rate_c_s: 60.0
  actuation_overshoot_c: 100.0 # ceiling = T_ref,act + overshoot + T_buffer (6.3.3)
  power_limit_w: 20.0          # P_max (6.3.2.2)
  psi_temp_step_c: 1.0         # inverse-model table resolution (6.3.2.2)
  psi_resistance_step_ohm: 0.01
  stress_range_mpa: [0.0, 400.0]
  probing:                     # El Dib's probing controllers (6.2.1)
    duty_step: 0.01
    step_s: 1.0
    falling_fraction: 0.6
    minus_duty: 0.045
    ramp_fraction: 0.8
    ramp_s: 2.0
    bangbang_high_fraction: 1.0
    bangbang_low_fraction: 0.5

# ---------------------------------------------------------------- the trial protocol (7.2)
trial:
  buffer_s: 2.0
  actuate_at_s: 60.0
  actuate_s: 10.0
  cooldown_s: 20.0
  no_priming_actuate_s: 20.0
