"""The *motor controller* module: gathers joint commands from every module and resolves
conflicts per DOF by priority (higher wins), as in priority-based arbitration [Pirjanian].

Usage::

    motor = MotorController(n_dofs=132)
    motor.offer("defensive_posture", priority=0, positions=full_guard)          # every DOF
    motor.offer("jab", priority=10, positions=q12, index=jab_dof_index)      # a subset
    q, owners = motor.resolve()    # full vector, and which module won each DOF
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Offer:
    module: str
    priority: int
    positions: np.ndarray
    index: np.ndarray | None  # None: the offer covers every DOF, in order


class MotorController:
    """Collects offers for one control tick and merges them by priority."""

    def __init__(self, n_dofs: int) -> None:
        if n_dofs < 1:
            raise ValueError("need at least one DOF")
        self.n_dofs = n_dofs
        self._offers: list[Offer] = []
        self.last: np.ndarray | None = None

    def offer(self, module: str, priority: int, positions: np.ndarray, index: np.ndarray | None = None) -> None:
        positions = np.asarray(positions, dtype=np.float64)
        expected = (self.n_dofs,) if index is None else (len(index),)
        if positions.shape != expected:
            raise ValueError(f"{module}: positions of shape {positions.shape}, expected {expected}")
        if not np.all(np.isfinite(positions)):
            raise ValueError(f"{module}: non-finite joint command")
        if index is not None:
            index = np.asarray(index, dtype=np.intp)
            if index.size and (index.min() < 0 or index.max() >= self.n_dofs):
                raise ValueError(f"{module}: DOF index out of range")
        self._offers.append(Offer(module, int(priority), positions, index))

    def resolve(self, commit: bool = True) -> tuple[np.ndarray | None, dict[str, int]]:
        """Merge this tick's offers (then forget them). Returns (full vector or None, DOFs won per module).

        DOFs nobody commands this tick keep the previous tick's value; before any full offer,
        None is returned (nothing safe to send yet). ``commit=False`` merges without remembering
        the result (used to look at neighbouring instants for feedforward).
        """
        offers, self._offers = sorted(self._offers, key=lambda o: o.priority), []
        if not offers and self.last is None:
            return None, {}
        q = self.last.copy() if self.last is not None else None
        owner = np.full(self.n_dofs, -1, dtype=np.intp)
        for i, o in enumerate(offers):  # ascending priority: later (higher) writes win
            if o.index is None:
                q = o.positions.copy()
                owner[:] = i
            elif q is not None:
                q[o.index] = o.positions
                owner[o.index] = i
        if q is None:
            return None, {}
        if commit:
            self.last = q
        won = {o.module: int(np.count_nonzero(owner == i)) for i, o in enumerate(offers)}
        return q.copy(), won
