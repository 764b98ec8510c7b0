"""Controllers: each module one controller, selected by name through smad.control.registry.

base.py           the contract (Command, State, Transition, ControlOutput, Controller)
common.py         what all controllers share: measurement bookkeeping, duty rules, states, PeakDetector
inner.py          the inner system of 6.3.1: thermal estimator, C_inner, dc = R·P/V_s²
inverse_model.py  Ψ, f, g, q of 6.3.2 as cached tables
priming.py        the priming controller (chapter 6)
no_priming.py     the No-priming Controller (7.1)
probing.py        El Dib's three probing controllers (6.2.1)
registry.py       make_controller(cfg, name)
bench.py          printed figures: step() cost, condition-A sweep
"""
