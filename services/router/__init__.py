"""A Zenoh router in a Python session, for rigs that span several hosts."""
