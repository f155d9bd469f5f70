"""Formatting shared by every report table: differences against a reference row."""

from __future__ import annotations

from eqrl_offline.stats import relative_pct


def delta_abs(value: float, ref: float, digits: int = 2) -> str:
    """``" (+0.05)"``: an absolute difference (success)."""
    return f" ({value - ref:+.{digits}f})"


def delta_pct(value: float, ref: float) -> str:
    """``" (-45.4%)"``: a relative difference (Rel. NFE, time); empty when the reference is 0."""
    return f" ({relative_pct(value, ref):+.1f}%)" if ref else ""


def deltas(r: dict, ref: dict) -> tuple[str, str, str]:
    """Success, Rel. NFE and modeled time of row ``r`` against ``ref``: ``(" (+0.05)", " (-45.4%)", " (-12.2%)")``."""
    return delta_abs(r["success"], ref["success"]), delta_pct(r["rel_nfe"], ref["rel_nfe"]), delta_pct(r["time_s"], ref["time_s"])


def break_even_steps(x: float | None) -> str:
    """Gradient steps after which a compiled run is ahead, compile included (None: the compiled update is no faster)."""
    return "never (no faster)" if x is None else f"{x:,.0f}"
