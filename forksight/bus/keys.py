"""Key expressions: ``forksight/<site>/agv/<agv>/…`` (the table lives in docs/bus.md)."""

from __future__ import annotations

from dataclasses import dataclass

SERVICES = ("sim-agv", "laser", "camera", "fusion", "safety", "gateway", "recorder")


def _check(part: str, what: str) -> str:
    if not part or any(c in part for c in "/*$?#"):
        raise ValueError(f"{what} {part!r} must be a non-empty key chunk without / * $ ? #")
    return part


@dataclass(frozen=True)
class Keys:
    site: str
    agv: str

    def __post_init__(self) -> None:
        _check(self.site, "site")
        _check(self.agv, "agv")

    @property
    def prefix(self) -> str:
        return f"forksight/{self.site}/agv/{self.agv}"

    @property
    def scan(self) -> str:
        return f"{self.prefix}/sensor/scan"

    @property
    def image(self) -> str:
        return f"{self.prefix}/sensor/image"

    @property
    def odom(self) -> str:
        return f"{self.prefix}/sensor/odom"

    @property
    def ident_laser(self) -> str:
        return f"{self.prefix}/ident/laser"

    @property
    def ident_camera(self) -> str:
        return f"{self.prefix}/ident/camera"

    @property
    def ident_fused(self) -> str:
        return f"{self.prefix}/ident/fused"

    @property
    def decision(self) -> str:
        return f"{self.prefix}/decision"

    @property
    def outcome(self) -> str:
        return f"{self.prefix}/outcome"

    @property
    def pick(self) -> str:
        return f"{self.prefix}/pick"

    def alive(self, service: str) -> str:
        return f"{self.prefix}/alive/{_check(service, 'service')}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"


def fleet(site: str, suffix: str) -> str:
    """Fleet-wide wildcard, e.g. fleet("demo", "ident/**")."""
    return f"forksight/{_check(site, 'site')}/agv/*/{suffix}"


def parse(key: str) -> tuple[str, str, str]:
    """(site, agv, suffix) of a forksight key; ValueError for anything else."""
    parts = str(key).split("/")
    if len(parts) < 5 or parts[0] != "forksight" or parts[2] != "agv":
        raise ValueError(f"not a forksight key: {key}")
    return parts[1], parts[3], "/".join(parts[4:])
