"""Discrete-time building blocks for compensators beside MCS/MCSMD (issue 11): transfer
functions (Tustin, ZOH, a direct-form-II-transposed filter), polynomial extrapolation
(Horiuchi et al. 1999) and adaptive time-series identification (Chae et al. 2013).

All of them do their work at construction (configure time); the per-cycle calls are plain
Python on floats, allocation-free, for the 1-4 kHz loop.
"""

from rtht.control.blocks.ats import ATSIdentifier
from rtht.control.blocks.discrete import DiscreteTF, frequency_response, tustin, zoh
from rtht.control.blocks.extrapolation import PolynomialExtrapolator, lagrange_weights

__all__ = [
    "ATSIdentifier",
    "DiscreteTF",
    "PolynomialExtrapolator",
    "frequency_response",
    "lagrange_weights",
    "tustin",
    "zoh",
]
