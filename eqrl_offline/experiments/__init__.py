"""Experiment drivers: the paper table, the benchmarks, the demo summary (they run the library, then write reports)."""
