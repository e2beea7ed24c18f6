"""Payload codecs: JSON for messages (pydantic models / Foxglove LaserScan), raw bytes for
images with their encoding and the metadata in the attachment. Every payload carries ids and
timestamps; the encoding names the schema so recorders know what they hold."""

from __future__ import annotations

import json
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, Field

from forksight.formats import LaserScan, scan_from_dict
from forksight.messages import (
    CameraIdentification,
    CameraImage,
    Envelope,
    FusedIdentification,
    LaserIdentification,
    Odometry,
    PickDecision,
    PickOutcome,
    PickRequest,
)

M = TypeVar("M", bound=BaseModel)


class LaserIdentBatch(Envelope):
    """All identifications from one laser elaboration (empty list = elaborated, none found)."""

    frame_id: str = "laser"
    scan_ids: list[str] = Field(default_factory=list)
    items: list[LaserIdentification] = Field(default_factory=list)
    error: str | None = None


class CameraIdentBatch(Envelope):
    frame_id: str = "camera"
    image_id: str = ""
    items: list[CameraIdentification] = Field(default_factory=list)
    error: str | None = None
    frames: int = 1  # still frames the image averaged (services/camera/burst.py)


class FusedBatch(Envelope):
    frame_id: str = "laser"
    laser_batch_id: str = ""
    camera_batch_id: str | None = None
    image_id: str | None = None  # lets an AGV wait for "its" image to be elaborated
    items: list[FusedIdentification] = Field(default_factory=list)
    error: str | None = None


SCHEMAS: dict[str, type[BaseModel]] = {
    "forksight.Odometry": Odometry,
    "forksight.CameraImage": CameraImage,
    "forksight.LaserIdentBatch": LaserIdentBatch,
    "forksight.CameraIdentBatch": CameraIdentBatch,
    "forksight.FusedBatch": FusedBatch,
    "forksight.PickRequest": PickRequest,
    "forksight.PickDecision": PickDecision,
    "forksight.PickOutcome": PickOutcome,
}
SCAN_SCHEMA = "foxglove.LaserScan"


def schema_name(model: BaseModel | type[BaseModel]) -> str:
    cls = model if isinstance(model, type) else type(model)
    return f"forksight.{cls.__name__}"


def json_encoding(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding("application/json").with_schema(schema)


def encode_model(m: BaseModel) -> tuple[bytes, zenoh.Encoding]:
    return m.model_dump_json().encode(), json_encoding(schema_name(m))


def decode_model(data: bytes, cls: type[M]) -> M:
    return cls.model_validate_json(data)


def encode_scan(scan: LaserScan) -> tuple[bytes, zenoh.Encoding]:
    return json.dumps(scan.to_dict(), separators=(",", ":")).encode(), json_encoding(SCAN_SCHEMA)


def decode_scan(data: bytes) -> LaserScan:
    return scan_from_dict(json.loads(data), "bus scan")


IMAGE_ENCODINGS = {"png": "image/png", "jpeg": "image/jpeg", "raw_bgr8": "application/octet-stream"}


def encode_image(meta: CameraImage, data: bytes) -> tuple[bytes, zenoh.Encoding, bytes]:
    """(payload, encoding, attachment): the image bytes untouched, metadata as attachment."""
    return data, zenoh.Encoding(IMAGE_ENCODINGS[meta.format]), meta.model_dump_json().encode()


def decode_image(attachment: bytes) -> CameraImage:
    return CameraImage.model_validate_json(attachment)


def schema_of(encoding: str) -> str | None:
    """'application/json;forksight.X' → 'forksight.X'."""
    return encoding.split(";", 1)[1] if ";" in encoding else None


def to_jsonable(m: BaseModel) -> dict[str, Any]:
    return m.model_dump(mode="json")
