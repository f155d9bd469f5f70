"""eqrl-offline: Elastic Queries RL (EQRL) for frozen flow-matching action policies, offline-first."""

from eqrl_offline.numerics import pin as _pin_numerics

_pin_numerics()  # oneMKL's COMPATIBLE branch, before any matrix product: the same numbers on other CPUs (numerics.py)

__version__ = "0.1.0"
