"""The reference rig: the paper's two-mass system as every shipped scenario carries it.

``r1 --(k_b,c_b)-- m_B --(k_c,c_c)-- m_A --(k_a,c_a)-- r2``, modes at 1.59 Hz and 3.80 Hz.
The paper publishes no values for its rig; the masses and springs give its second mode, and
the damping is the value at which the paper's observations reproduce (docs/method.md, and
``bench/damping_sweep.py`` for the runs behind it). This is the one place the defaults live:
:class:`sims.two_mass.TwoMassSpecimen`, :class:`sims.two_mass.EmulatedPart` and the rig config's
``SpecimenConfig``/``EmulatedConfig`` take theirs from here. No imports, so reading it is free.
"""

M_A = 1.0  # kg
K_A = 100.0  # N/m
K_C = 235.0  # N/m
M_B = 1.0  # kg
K_B = 100.0  # N/m
#: N s/m, every damper of the rig (c_a, c_b, c_c): lightly damped (0.75 % and 0.94 % of
#: critical in the two modes). The first scenarios used 1.0, which misses two of the paper's
#: observations (docs/method.md).
DAMPING = 0.15
C_A = C_B = C_C = DAMPING
