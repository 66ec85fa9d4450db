"""Scene simulators of the two papers' experiments (tabletop: Li et al. III; workcell: Hahn et al. 4)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Optional


def dataset_or_simulate(scenario: str, data: Optional[Path], seed: int, small: bool) -> tuple[Path, bool]:
    """``data`` if given, else a fresh no-video dataset simulated into a temp dir; returns (dir, simulated)."""
    if data is not None:
        return Path(data), False
    if scenario == "tabletop":
        from .tabletop import simulate_dataset
    else:
        from .workcell import simulate_dataset
    out = Path(tempfile.mkdtemp(prefix=f"actrec-{scenario}-"))
    simulate_dataset(out, seed=seed, video=False, small=small)
    return out, True
