"""eqrl-offline: Elastic Queries RL (EQRL) for frozen flow-matching action policies, offline-first."""

__version__ = "0.1.0"
