"""Latency profiles: what one query of K denoising steps costs in time, so that a schedule's saving is stated in
seconds and not only in NFE (no project imports).

A VLA query pays a fixed prefix (the vision-language pass, once per query) and then K times the cost of one
denoising step:

    latency(K) = prefix + K · step                                  (one query, batch 1)
    modeled episode time = steps / control rate + Σ_queries latency(K_j)   (synchronous execution, as on a robot)

So fewer queries (longer chunks C) save whole prefixes, and fewer steps save K · step. ``measured`` is our own
sampler, timed in the run; the built-ins are published π0 figures (their sources below).
"""

from __future__ import annotations

from dataclasses import dataclass

from eqrl_offline.errors import EqrlError

MEASURED = "measured"


@dataclass(frozen=True)
class LatencyProfile:
    """prefix (s, once per query) + step (s, per denoising step); ``source`` says where the figures come from."""

    name: str
    prefix_s: float
    step_s: float
    source: str = ""

    def query_s(self, k: int) -> float:
        """latency(K) = prefix + K · step."""
        return self.prefix_s + k * self.step_s


BUILTIN = {
    "pi0-desktop": LatencyProfile(
        "pi0-desktop", 0.027, 0.0015,
        "dexmal/realtime-vla issue #28: π0 takes 27 ms for the prefix alone and 42 ms with 10 denoising steps, "
        "so 1.5 ms per step"),
    "pi0-lerobot-4090": LatencyProfile(
        "pi0-lerobot-4090", 0.027, 0.020,
        "huggingface/lerobot issue #1537: about 20 ms per denoising step of LeRobot's π0 on an RTX 4090; that "
        "issue times the steps only, so the prefix is pi0-desktop's 27 ms"),
}


def parse_latency_profile(text: str, flag: str = "--latency-profile") -> str | LatencyProfile:
    """``measured``, a built-in name, or ``PREFIX_MS,STEP_MS`` (e.g. ``27,1.5``). ``measured`` stays a name: its
    figures are timed in the run."""
    if text == MEASURED:
        return MEASURED
    if text in BUILTIN:
        return BUILTIN[text]
    parts = text.split(",")
    try:
        prefix_ms, step_ms = (float(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        prefix_ms = step_ms = None
    if prefix_ms is None or step_ms is None or not (prefix_ms >= 0 and step_ms > 0) or max(prefix_ms, step_ms) == float("inf"):
        raise EqrlError(flag, f"{text!r}: expected {MEASURED}, one of {', '.join(BUILTIN)}, or PREFIX_MS,STEP_MS with "
                              "prefix >= 0 and step > 0 (e.g. 27,1.5)")
    return LatencyProfile(f"{prefix_ms:g},{step_ms:g}", prefix_ms / 1000, step_ms / 1000, "given on the command line")


def profiles_for(measured: LatencyProfile, chosen: str | LatencyProfile) -> dict[str, LatencyProfile]:
    """The profiles every summary reports: ``measured`` (our sampler, timed in this run), the built-ins, and the one
    the user chose if it is none of those."""
    out = {MEASURED: measured, **BUILTIN}
    if isinstance(chosen, LatencyProfile):
        out.setdefault(chosen.name, chosen)
    return out
