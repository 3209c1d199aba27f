"""Errors of the bus layer."""


class BusError(RuntimeError):
    """Something went wrong talking over Zenoh."""


class QueryTimeout(BusError):
    """A query got no reply in time (no queryable, or it is too slow)."""


class RemoteError(BusError):
    """The queryable answered with an error; the message says why."""


class QueryRefused(BusError):
    """A queryable refuses this request on purpose (disabled, busy); the reply says why."""

    def __init__(self, message: str, reason: str = "refused"):
        super().__init__(message)
        self.reason = reason  # its short name, counted per reason
