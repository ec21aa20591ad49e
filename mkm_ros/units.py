"""Unit conversions used only at the edges (inputs, outputs); everything inside is SI."""

G0 = 9.80665  # standard gravity, m/s² per g
KMH = 1.0 / 3.6  # m/s per km/h
KN = 1.0e3  # N per kN

# mass_states' JointState effort: the mass times its streamed acceleration, N (JointState's
# effort of a prismatic joint); the run event says so in "effort_unit" beside "masses_kg". A
# recording whose events lack the field (before 2026-12-21) carries the acceleration there.
EFFORT_UNIT = 'N'
