"""eqrl-offline: Elastic Queries RL (EQRL) for frozen flow-matching action policies, offline-first."""

from eqrl_offline.numerics import apply_from_env as _numerics_from_env

_numerics_from_env()  # EQRL_NUMERICS=reproducible pins oneMKL before any matrix product (numerics.py); else nothing

__version__ = "0.1.0"
