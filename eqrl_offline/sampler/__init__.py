"""Frozen samplers F(o, w, K): the interface, the built-in flow-matching policy, LeRobot adapters."""

from eqrl_offline.sampler.interface import FrozenSampler, tile_latent

__all__ = ["FrozenSampler", "load_sampler", "tile_latent"]


def load_sampler(path, device: str = "cpu", raw_units: bool = False) -> FrozenSampler:
    """Load a sampler checkpoint directory (built-in flow policy, or a LeRobot policy via its adapter, with its
    processors; ``raw_units`` lets a LeRobot folder without them through)."""
    from pathlib import Path

    from eqrl_offline.sampler.flow import load_flow_sampler

    p = Path(path)
    if (p / "config.json").is_file() and '"eqrl-flow"' in (p / "config.json").read_text():
        return load_flow_sampler(p, device=device)
    from eqrl_offline.sampler.lerobot_adapters import load_lerobot_sampler

    return load_lerobot_sampler(p, device=device, raw_units=raw_units)
