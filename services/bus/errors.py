"""Errors of the bus layer."""


class BusError(RuntimeError):
    """Something went wrong talking over Zenoh."""


class QueryTimeout(BusError):
    """A query got no reply in time (no queryable, or it is too slow)."""


class RemoteError(BusError):
    """The queryable answered with an error; the message says why."""
