"""Scene simulators of the two papers' experiments (tabletop: Li et al. III; workcell: Hahn et al. 4)."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import Iterator, Optional


@contextlib.contextmanager
def dataset_or_simulate(scenario: str, data: Optional[Path], seed: int, small: bool) -> Iterator[tuple[Path, bool]]:
    """``data`` if given, else a fresh no-video dataset simulated into a temp dir that is removed on exit;
    yields (dir, simulated)."""
    if data is not None:
        yield Path(data), False
        return
    if scenario == "tabletop":
        from .tabletop import simulate_dataset
    else:
        from .workcell import simulate_dataset
    with tempfile.TemporaryDirectory(prefix=f"actrec-{scenario}-") as tmp:
        simulate_dataset(Path(tmp), seed=seed, video=False, small=small)
        yield Path(tmp), True
