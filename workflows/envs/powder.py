"""The powder on the inner wall of the vial: a map of angular sectors by height bands.

Angles and heights are in the vial's own frame, so the map turns with the vial. Sector ``k`` is
centred on the angle ``k * 2*pi / sectors``; angle 0 is the vial's local +x axis, which faces the
tool when the vial has not been rotated.
"""

from __future__ import annotations

import math

import numpy as np

from workflows.envs.config import PowderProfile, PowderSpec


class PowderMap:
    """Amount of powder (0..1) per cell, and the sweeping that removes it."""

    def __init__(self, spec: PowderSpec) -> None:
        self.spec = spec
        self.sector_width = 2 * math.pi / spec.sectors
        self.band_edges = np.linspace(spec.z_min, spec.z_max, spec.bands + 1)
        self.initial = self._profile(spec)
        self.cells = self.initial.copy()

    @staticmethod
    def _profile(spec: PowderSpec) -> np.ndarray:
        cells = np.zeros((spec.sectors, spec.bands))
        if spec.profile is PowderProfile.full:
            cells[:] = 1.0
        elif spec.profile is PowderProfile.one_side:
            # Crystals grown on one side only: the half of the wall centred on sector 0.
            angles = np.arange(spec.sectors) * 2 * math.pi / spec.sectors
            cells[np.cos(angles) > 1e-9] = 1.0
        else:
            rng = np.random.default_rng(spec.seed)
            cells[:] = (rng.random((spec.sectors, spec.bands)) < 0.4).astype(float)
            if not cells.any():
                cells[rng.integers(spec.sectors), rng.integers(spec.bands)] = 1.0
        return cells

    def reset(self) -> None:
        self.cells = self.initial.copy()

    @property
    def total_initial(self) -> float:
        return float(self.initial.sum())

    def remaining_fraction(self) -> float:
        """Fraction of the initial powder still on the wall."""
        total = self.total_initial
        return float(self.cells.sum() / total) if total > 0 else 0.0

    def swept_cells(self, angle: float, half_width: float, z_from: float, z_to: float) -> tuple[np.ndarray, np.ndarray]:
        """Indices (sectors, bands) of the cells that a blade edge covering ``angle +- half_width``
        touches while its tip moves from height ``z_from`` to ``z_to``."""
        lo_z, hi_z = min(z_from, z_to), max(z_from, z_to)
        edges = self.band_edges
        bands = np.nonzero((edges[1:] > lo_z) & (edges[:-1] <= hi_z))[0]
        if bands.size == 0:
            return np.empty(0, dtype=int), np.empty(0, dtype=int)
        first = math.floor((angle - half_width + self.sector_width / 2) / self.sector_width)
        last = math.floor((angle + half_width + self.sector_width / 2) / self.sector_width)
        sectors = np.unique(np.arange(first, last + 1) % self.spec.sectors)
        s, b = np.meshgrid(sectors, bands, indexing="ij")
        return s.ravel(), b.ravel()

    def sweep(self, angle: float, half_width: float, z_from: float, z_to: float) -> float:
        """Scrape the swept cells; returns the removed powder as a fraction of the initial total."""
        lo_z, hi_z = min(z_from, z_to), max(z_from, z_to)
        edges = self.band_edges
        # Bands b with edges[b+1] > lo_z and edges[b] <= hi_z: a contiguous run (same rule as swept_cells).
        first_band = int(np.searchsorted(edges[1:], lo_z, side="right"))
        last_band = int(np.searchsorted(edges[:-1], hi_z, side="right")) - 1
        total = self.total_initial
        if first_band > last_band or total <= 0:
            return 0.0
        width = self.sector_width
        first = math.floor((angle - half_width + width / 2) / width)
        last = math.floor((angle + half_width + width / 2) / width)
        keep = 1.0 - self.spec.removal_efficiency
        removed = 0.0
        for sector in {k % self.spec.sectors for k in range(first, last + 1)}:
            row = self.cells[sector, first_band : last_band + 1]
            removed += float(row.sum()) * self.spec.removal_efficiency
            row *= keep
        return removed / total

    def sector_remaining(self) -> np.ndarray:
        """Powder left per sector, as a fraction of that sector's initial powder (0 where none was)."""
        initial = self.initial.sum(axis=1)
        left = self.cells.sum(axis=1)
        return np.divide(left, initial, out=np.zeros_like(left), where=initial > 0)
