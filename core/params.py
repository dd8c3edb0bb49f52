"""Parameters of the skeleton extractor. Every default is derived from the cloud itself;
any value set here overrides the derived one."""

from __future__ import annotations

from dataclasses import dataclass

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
    # twigs shorter than this many junction radii are noise and get pruned
    prune: float = 1.6
    # junctions closer than this many local radii are one joint
    merge: float = 2.0
    # Taubin smoothing passes along each chain
    smooth: int = 12
    # the planes are evaluated on at most this many representative points
    max_points: int = 40_000

    def check(self) -> None:
        if not 0.5 <= self.thickness <= 6:
            raise SliceRigError(f"Slab thickness must be 0.5 to 6 point spacings (got {self.thickness}): "
                                "thinner holds no ring, thicker blurs the cross-section.")
        if not 0.5 <= self.angle_step <= 30:
            raise SliceRigError(f"Angle step must be between 0.5 and 30 degrees (got {self.angle_step}).")
        if self.neighbours < 6:
            raise SliceRigError(f"Use at least 6 neighbours for normals (got {self.neighbours}).")
        if not 2.2 <= self.ball <= 12:
            raise SliceRigError(f"Search ball must be 2.2 to 12 local radii (got {self.ball}): smaller cannot hold a whole cross-section.")
        if not 0.1 <= self.seed_spacing <= 3:
            raise SliceRigError(f"Seed spacing must be 0.1 to 3 local radii (got {self.seed_spacing}).")
        if self.max_points < 2000:
            raise SliceRigError(f"Evaluate planes on at least 2000 points (got {self.max_points}).")
