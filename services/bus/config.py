"""Bus settings: a Zenoh profile file under deploy/zenoh plus command-line overrides."""

from __future__ import annotations

import argparse
import socket
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas import keys

PROFILE_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
ENDPOINT_PREFIXES = ("tcp/", "udp/", "tls/", "quic/", "ws/", "unixsock-stream/")


class BusSettings(BaseModel):
    """Where and how a process joins the bus."""

    model_config = ConfigDict(extra="forbid")

    profile: str = Field("default", description="name of deploy/zenoh/<name>.json5, or a path to a json5 file")
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to (replace the profile's)")
    listen: list[str] = Field(default_factory=list, description="endpoints to listen on (replace the profile's)")
    mode: str | None = Field(None, description="peer, client or router (overrides the profile)")
    rig: str = Field("default", description="rig namespace: keys live under eyehand/<rig>/")
    shm: bool = Field(True, description="shared memory with peers on this host: frames written into it, read in place "
                                        "(peers on other hosts get bytes over the network either way)")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        for ep in value:
            if not ep.startswith(ENDPOINT_PREFIXES):
                raise ValueError(f"endpoint {ep!r} must start with one of {', '.join(ENDPOINT_PREFIXES)}")
        return value

    @field_validator("mode")
    @classmethod
    def _mode(cls, value: str | None) -> str | None:
        if value not in (None, "peer", "client", "router"):
            raise ValueError(f"mode {value!r} must be peer, client or router")
        return value

    @field_validator("rig")
    @classmethod
    def _rig(cls, value: str) -> str:
        return keys.check_name("rig", value)

    def profile_path(self) -> Path:
        candidate = Path(self.profile)
        if candidate.suffix in (".json5", ".json") or "/" in self.profile:
            path = candidate
        else:
            path = PROFILE_DIR / f"{self.profile}.json5"
        if not path.is_file():
            known = sorted(p.stem for p in PROFILE_DIR.glob("*.json5"))
            raise FileNotFoundError(f"zenoh profile {self.profile!r} not found ({path}); known profiles: {', '.join(known)}")
        return path

    @classmethod
    def loopback(cls, port: int, rig: str = "default", **kw) -> BusSettings:
        """A private loopback bus on `port` (tests, benches): same shape as the default profile."""
        ep = f"tcp/127.0.0.1:{port}"
        return cls(listen=[ep, "tcp/127.0.0.1:0"], connect=[ep], rig=rig, **kw)

    def cli_args(self) -> list[str]:
        """These settings as command-line options of any eyehand service (to start children)."""
        out = ["--zenoh-profile", self.profile, "--rig", self.rig]
        for ep in self.connect:
            out += ["--connect", ep]
        for ep in self.listen:
            out += ["--listen", ep]
        if self.mode:
            out += ["--mode", self.mode]
        if not self.shm:
            out.append("--no-shm")
        return out


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (private buses: tests, benches, eval)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("bus (Zenoh)")
    g.add_argument("--zenoh-profile", default="default", help="deploy/zenoh/<name>.json5 or a path (default: %(default)s)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/10.0.0.5:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7448 (repeatable)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="override the profile's mode")
    g.add_argument("--port", type=int, default=None, metavar="P",
                   help="private loopback bus on port P (like the default profile's 7447): listen on P and a random "
                        "port, connect to P. Note --listen replaces the listeners: a peer with none cannot be reached directly")
    g.add_argument("--rig", default="default", help="rig namespace (default: %(default)s)")
    g.add_argument("--no-shm", dest="shm", action="store_false",
                   help="no shared memory: frames to and from peers on this host go as bytes over the loopback link")


def bus_settings_from_args(args: argparse.Namespace) -> BusSettings:
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise ValueError(f"--port {args.port} is out of range 1..65535")
        ep = f"tcp/127.0.0.1:{args.port}"
        return BusSettings(profile=args.zenoh_profile, connect=[ep, *args.connect], listen=[ep, "tcp/127.0.0.1:0", *args.listen],
                           mode=args.mode, rig=args.rig, shm=args.shm)
    return BusSettings(profile=args.zenoh_profile, connect=args.connect, listen=args.listen, mode=args.mode, rig=args.rig,
                       shm=args.shm)
