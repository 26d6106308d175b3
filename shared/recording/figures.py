"""Where each joint stream's figure stands in a recording's 3D scene, the same in Rerun and in
Foxglove: the robot at the origin, each mocap stream's figure beside it along +y (the robot's left),
in the order the streams first appear.
"""

from __future__ import annotations

from pathlib import Path

MOCAP_SPACING_M = 1.2


def resolve(path: str | Path) -> Path:
    """A relative path as given if it exists from here, else relative to the repository root
    (the recorder's model and primitive folders default to repository paths)."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return Path(__file__).resolve().parents[2] / p


class FigurePlaces:
    """``offset("mocap/human")`` -> (0, 1.2, 0) for the first mocap stream, (0, 2.4, 0) for the next."""

    def __init__(self, spacing_m: float = MOCAP_SPACING_M) -> None:
        self.spacing_m = spacing_m
        self._slots: dict[str, int] = {}

    def offset(self, base: str) -> tuple[float, float, float]:
        """The translation of the figure of stream ``base`` (``source/stream``) from the world origin."""
        if not base.startswith("mocap/"):
            return (0.0, 0.0, 0.0)
        slot = self._slots.get(base)
        if slot is None:
            slot = self._slots[base] = len(self._slots) + 1
        return (0.0, self.spacing_m * slot, 0.0)
