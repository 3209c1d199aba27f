"""Settings of the reward service."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas import keys


class RewardSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    cameras: list[str] = Field(default_factory=lambda: ["main"], min_length=1, max_length=4)
    # camera -> model file; "*" applies to every camera without its own.
    models: dict[str, Path]
    device: str = "auto"
    buffer: int = Field(64, ge=2, le=10_000, description="frames kept per camera")
    stream_gap: int = Field(2, ge=1, le=64, description="monitoring vector: R(frame seq-k -> seq)")
    wait_s: float = Field(0.5, ge=0, le=10, description="how long a query waits for a frame still in flight")
    query_workers: int = Field(2, ge=1, le=64, description="threads answering pair queries for frames held")
    query_backlog: int = Field(256, ge=1, le=10_000, description="pair queries queued beyond that; more are refused as busy")
    # Queries for frames on their way wait apart (services/bus Bus.queryable's slow lane): this many
    # threads wait at a time, and this many queries queue for them; more are refused as busy.
    wait_workers: int = Field(2, ge=1, le=64)
    wait_backlog: int = Field(16, ge=1, le=10_000)
    # A fleet: serve these rigs' namespaces at once, one frame ring per rig and camera, the
    # models loaded once. Empty: the bus's own rig (--rig).
    rigs: list[str] = Field(default_factory=list, max_length=64)
    # torch intra-op threads; 0 keeps torch's default (one per core). One frame at a time is a
    # tiny job, and on a busy CPU threads that wait on each other cost far more than they give:
    # measured on 2 shared cores (load 14-17), a 128 px forward took 3.7-5.8 ms with 1 thread
    # and 240-390 ms with 2.
    threads: int = Field(1, ge=0, le=256)
    # Frames of all cameras and rigs that arrive within this many ms of the oldest one waiting go
    # through the network as one batch (services/reward/batch.py); 0: one frame at a time, on the
    # thread that received it.
    batch_window_ms: float = Field(5.0, ge=0, le=1000)
    batch_max: int = Field(64, ge=1, le=4096, description="most jobs in one batch")

    @field_validator("device")
    @classmethod
    def _device(cls, v: str) -> str:
        if v not in ("auto", "cpu") and not v.startswith("cuda"):
            raise ValueError(f"device {v!r} is invalid: use auto, cpu, cuda or cuda:N")
        return v

    @field_validator("rigs")
    @classmethod
    def _rigs(cls, v: list[str]) -> list[str]:
        for rig in v:
            keys.check_name("rig", rig)
        dupes = sorted({r for r in v if v.count(r) > 1})
        if dupes:
            raise ValueError(f"rigs {', '.join(dupes)} given more than once")
        return v

    def model_for(self, camera: str) -> Path:
        path = self.models.get(camera) or self.models.get("*")
        if path is None:
            raise ValueError(f"no model for camera {camera!r}: give --model PATH or --model {camera}=PATH")
        if not path.is_file():
            raise FileNotFoundError(f"model file {path} for camera {camera!r} does not exist (train one with `eyehand train`)")
        return path


def parse_model_args(values: list[str]) -> dict[str, Path]:
    """`PATH` (all cameras) or `CAMERA=PATH`."""
    out: dict[str, Path] = {}
    for v in values:
        cam, sep, path = v.partition("=")
        if sep and "/" not in cam:
            out[cam] = Path(path)
        else:
            out["*"] = Path(v)
    return out


def parse_rigs(value: str | None) -> list[str]:
    """`rig1,rig2,rig3` -> names (blanks dropped); None or empty -> [] (the bus's own rig)."""
    return [r.strip() for r in (value or "").split(",") if r.strip()]
