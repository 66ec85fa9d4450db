"""One colour per label name, the same on the labeling page and in the Rerun viewer.

Names of a scenario's vocabulary get distinct palette entries in a fixed
order (the paper vocabulary in ``annotations/vocabularies/`` first, so its
colours never move; then labels the store or a model adds); any other name
falls back to a hash of the name. ``static/api.js`` uses the same palette
and the same hash, and reads the assigned colours from
``GET /api/vocabulary/{scenario}`` (field ``colors``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Optional

VOCAB_DIR = Path(__file__).resolve().parents[1] / "annotations" / "vocabularies"

# tab10 first (strong, distinct), then ten further distinct hues
PALETTE_HEX = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#393b79", "#e7ba52", "#637939", "#ad494a", "#7b4173", "#3182bd", "#e6550d", "#31a354", "#843c39", "#a55194",
]
PALETTE = [[int(h[i:i + 2], 16) for i in (1, 3, 5)] for h in PALETTE_HEX]


def hashed_color(name: str) -> list[int]:
    """The fallback colour of a name no vocabulary lists (same hash as static/api.js)."""
    h = 0
    for ch in str(name):
        h = (h * 131 + ord(ch)) & 0xFFFFFFFF
    return list(PALETTE[h % len(PALETTE)])


def display_name(entry: dict) -> str:
    """How a vocabulary entry is shown: ``take cup`` for a primitive, the label otherwise."""
    label, obj = entry.get("label", ""), entry.get("object")
    return f"{label} {obj}" if obj and obj != label else str(label)


def names_of_layers(layers: dict) -> list[str]:
    out: list[str] = []
    for entries in layers.values():
        for e in entries:
            n = display_name(e)
            if n not in out:
                out.append(n)
    return out


def paper_names(scenario: str, vocab_dir: Optional[Path] = None) -> list[str]:
    path = (vocab_dir or VOCAB_DIR) / f"{scenario}.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return []
    return names_of_layers(doc.get("layers", {}))


def label_colors(scenario: str, extra_names: Iterable[str] = (), vocab_dir: Optional[Path] = None) -> dict[str, list[int]]:
    """Distinct colours for the paper vocabulary of ``scenario``, then ``extra_names`` (palette order, wrapping)."""
    names: list[str] = []
    for n in [*paper_names(scenario, vocab_dir), *extra_names]:
        if n and n not in names:
            names.append(n)
    return {n: list(PALETTE[i % len(PALETTE)]) for i, n in enumerate(names)}


def to_hex(rgb: list[int]) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb[:3])
