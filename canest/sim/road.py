"""The road: friction μ by segment of travelled distance, and a grade profile.

Surfaces (typical peak friction, thesis §3.6 and common practice): dry asphalt ≈ 1.0, wet 0.5–0.7,
packed snow ≈ 0.3, ice ≈ 0.1. A surface also scales the tyre's slip stiffness (λ_K): low-friction
surfaces are softer, which is why the slip stiffness alone does not identify μ (thesis §3.6.1).

Each wheel reads μ at its own position along the path (the front axle meets a new surface l_f
ahead of the CoG and the rear axle l_r behind it); a segment may have a different μ on the right
wheels (split-μ). The grade is a piecewise-linear function of distance (rise/run); θ = atan(grade).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

SURFACES: dict[str, tuple[float, float]] = {
    # name: (μ, slip-stiffness scale)
    "dry": (1.0, 1.0),
    "wet": (0.6, 0.9),
    "snow": (0.3, 0.6),
    "ice": (0.1, 0.45),
}


@dataclass(frozen=True)
class Segment:
    """From ``start_m`` (travelled distance) until the next segment."""

    start_m: float
    surface: str = "dry"
    mu: Optional[float] = None          # overrides the surface's μ
    mu_right: Optional[float] = None    # split-μ: right wheels
    stiffness_scale: Optional[float] = None

    @property
    def mu_left_value(self) -> float:
        return self.mu if self.mu is not None else SURFACES[self.surface][0]

    @property
    def mu_right_value(self) -> float:
        return self.mu_right if self.mu_right is not None else self.mu_left_value

    @property
    def kscale(self) -> float:
        return self.stiffness_scale if self.stiffness_scale is not None else SURFACES[self.surface][1]


@dataclass(frozen=True)
class Road:
    segments: Sequence[Segment] = field(default_factory=lambda: (Segment(0.0, "dry"),))
    grade_points: Sequence[tuple[float, float]] = ()   # (distance m, grade rise/run)

    def __post_init__(self):
        for s in self.segments:
            if s.surface not in SURFACES:
                raise ValueError(f"unknown road surface {s.surface!r} (known: {', '.join(SURFACES)})")
        starts = [s.start_m for s in self.segments]
        if not starts or starts != sorted(starts):
            raise ValueError("road segments must be given in increasing start_m")

    def segment_bounds(self, s: float) -> tuple[float, float]:
        """[start, end) of the segment at distance s (the first extends to −∞, the last to +∞)."""
        starts = [seg.start_m for seg in self.segments]
        i = max(bisect.bisect_right(starts, s) - 1, 0)
        lo = starts[i] if i > 0 else -math.inf
        hi = starts[i + 1] if i + 1 < len(starts) else math.inf
        return lo, hi

    def grade_piece(self, s: float) -> tuple[float, float, float, float, float]:
        """The linear piece of θ(s) around s: (lo, hi, s_ref, θ(s_ref), dθ/ds), lo ≤ s < hi."""
        gx = [p[0] for p in self.grade_points]
        gy = [math.atan(p[1]) for p in self.grade_points]
        if not gx:
            return -math.inf, math.inf, 0.0, 0.0, 0.0
        if s < gx[0]:
            return -math.inf, gx[0], gx[0], gy[0], 0.0
        if s >= gx[-1]:
            return gx[-1], math.inf, gx[-1], gy[-1], 0.0
        i = bisect.bisect_right(gx, s) - 1
        return gx[i], gx[i + 1], gx[i], gy[i], (gy[i + 1] - gy[i]) / (gx[i + 1] - gx[i])

    def lookup(self):
        """Fast scalar look-ups for the kernel: (mu_at(s, right) -> (μ, λ_K), grade_at(s) -> (θ, dθ/ds))."""
        starts = [s.start_m for s in self.segments]
        left = [(s.mu_left_value, s.kscale) for s in self.segments]
        right = [(s.mu_right_value, s.kscale) for s in self.segments]

        def mu_at(s: float, is_right: bool):
            i = bisect.bisect_right(starts, s) - 1
            if i < 0:
                i = 0
            return (right if is_right else left)[i]

        gx = [p[0] for p in self.grade_points]
        gy = [math.atan(p[1]) for p in self.grade_points]

        def grade_at(s: float):
            if not gx:
                return 0.0, 0.0
            if s <= gx[0]:
                return gy[0], 0.0
            if s >= gx[-1]:
                return gy[-1], 0.0
            i = bisect.bisect_right(gx, s) - 1
            slope = (gy[i + 1] - gy[i]) / (gx[i + 1] - gx[i])
            return gy[i] + slope * (s - gx[i]), slope

        return mu_at, grade_at
