"""The Zenoh bus: sessions from profile files, typed pub/sub/query helpers, liveliness."""

from services.bus.config import BusSettings, add_bus_arguments, bus_settings_from_args, free_loopback_port
from services.bus.errors import BusError, QueryRefused, QueryTimeout, RemoteError
from services.bus.session import SLOW, Bus, Publisher, RejectLog

__all__ = [
    "SLOW",
    "Bus",
    "BusError",
    "BusSettings",
    "Publisher",
    "QueryRefused",
    "QueryTimeout",
    "RejectLog",
    "RemoteError",
    "add_bus_arguments",
    "bus_settings_from_args",
    "free_loopback_port",
]
