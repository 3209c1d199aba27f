"""Errors raised while encoding or decoding bus messages."""


class SchemaError(ValueError):
    """A message could not be encoded or decoded; names the key, the field and the reason."""

    def __init__(self, reason: str, *, key: str | None = None, field: str | None = None):
        self.reason = reason
        self.key = key
        self.field = field
        where = []
        if key:
            where.append(f"key {key!r}")
        if field:
            where.append(f"field {field!r}")
        super().__init__(f"{', '.join(where)}: {reason}" if where else reason)
