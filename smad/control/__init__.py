"""Controllers: each module one controller, selected by name through smad.control.registry."""
