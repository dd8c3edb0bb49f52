"""Parameters of the skeleton extractor. Every default is derived from the cloud itself;
any value set here overrides the derived one."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

from .errors import SliceRigError


@dataclass(frozen=True)
class SkeletonParams:
    # thickness λ of a cutting slab, in point spacings of the level it is cut on (the level
    # that fits the local radius), so it means the same on every scan and every part
    thickness: float = 1.5
    # angle step θ of both sweeps, in degrees (the paper uses 5-10)
    angle_step: float = 5.0
    # neighbours for normals and border detection
    neighbours: int = 16
    # radius of the search ball around a seed, in local radii (must hold a whole ring)
    ball: float = 2.8
    # distance between seeds, in local radii: the seeds are the points of the finest
    # pyramid level this sparse (smaller: more seeds, slower; planes are evaluated on the
    # finer level that fits the local radius either way)
    seed_spacing: float = 0.35
    # twigs shorter than this many junction radii are noise and get pruned (unless thin
    # enough to stick out of the junction's body, core/graph.PROTRUDE)
    prune: float = 1.6
    # junctions closer than this many local radii are one joint
    merge: float = 2.0
    # Taubin smoothing passes along each chain
    smooth: int = 12
    # the planes are evaluated on at most this many representative points
    max_points: int = 40_000

    def check(self) -> None:
        """Refuse values the extractor cannot use, by name, before any work. A bound is met
        within float32 rounding (the panel stores floats in single precision)."""
        _finite(self)
        if not _within(self.thickness, 0.5, 6):
            raise SliceRigError(f"Slab thickness must be 0.5 to 6 point spacings (got {self.thickness:g}): "
                                "thinner holds no ring, thicker blurs the cross-section.")
        if not _within(self.angle_step, 0.5, 30):
            raise SliceRigError(f"Angle step must be between 0.5 and 30 degrees (got {self.angle_step:g}).")
        if self.neighbours < 6:
            raise SliceRigError(f"Use at least 6 neighbours for normals (got {self.neighbours}).")
        if not _within(self.ball, 2.2, 12):
            raise SliceRigError(f"Search ball must be 2.2 to 12 local radii (got {self.ball:g}): "
                                "smaller cannot hold a whole cross-section.")
        if not _within(self.seed_spacing, 0.1, 3):
            raise SliceRigError(f"Seed spacing must be 0.1 to 3 local radii (got {self.seed_spacing:g}).")
        if self.max_points < 2000:
            raise SliceRigError(f"Evaluate planes on at least 2000 points (got {self.max_points}).")


def _finite(params: SkeletonParams) -> None:
    for f in fields(params):
        value = getattr(params, f.name)
        if not isinstance(value, numbers.Real) or isinstance(value, bool) or not math.isfinite(value):
            raise SliceRigError(f"The setting {f.name.replace('_', ' ')} must be a finite number (got {value!r}).")


def _within(value: float, lo: float, hi: float) -> bool:
    slack = 1e-6 * max(abs(lo), abs(hi))  # float32 keeps ~7 digits: 0.5 comes back as 0.49999999
    return lo - slack <= value <= hi + slack
