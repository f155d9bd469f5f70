"""Diagnostics computed from artifacts (eval logs, score tables, adaptors), written through ``report/``."""
