"""Identification KPIs with the thesis's definitions (§3.3.3, Tables 3.3–3.5, Appendix A).

A *request* is one elaboration. It ends in a true identification (within ±5 cm and ±3° of
the truth), a false one, a null one (counted as neither, thesis "Zero Id."), or no
identification. The campaign's "theoretical" number is the count of elaborations that
answered (true + false + null); the ratios below are the thesis's:

    identification ratio     = true / theoretical
    false-detection ratio    = false / theoretical
    unsuccessful elaboration = none / theoretical
    efficiency               = true / requests
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

CORRECT_POS_M = 0.05
CORRECT_ANG_RAD = 0.05235987755982988  # 3°


@dataclass
class IdentCounts:
    requests: int = 0
    true: int = 0
    false: int = 0
    null: int = 0
    none: int = 0

    def add(self, other: IdentCounts) -> IdentCounts:
        return IdentCounts(*(a + b for a, b in zip(astuple(self), astuple(other), strict=True)))

    @property
    def theoretical(self) -> int:
        return self.true + self.false + self.null

    def ratios(self) -> dict[str, float | None]:
        th, rq = self.theoretical, self.requests

        def r(n: int, d: int) -> float | None:
            return None if d == 0 else n / d

        return {
            "identification_ratio": r(self.true, th),
            "false_detection_ratio": r(self.false, th),
            "unsuccessful_elaboration": r(self.none, th),
            "efficiency": r(self.true, rq),
        }

    def as_dict(self) -> dict:
        return {**asdict(self), "theoretical": self.theoretical, **self.ratios()}


def astuple(c: IdentCounts) -> tuple[int, ...]:
    return (c.requests, c.true, c.false, c.null, c.none)


def is_correct(dx: float, dy: float, dtheta: float) -> bool:
    """Thesis correctness: within ±5 cm (each axis) and ±3° of the ground truth."""
    return abs(dx) <= CORRECT_POS_M and abs(dy) <= CORRECT_POS_M and abs(dtheta) <= CORRECT_ANG_RAD
