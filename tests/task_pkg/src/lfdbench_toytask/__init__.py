"""A third-party task for lfdbench's tests: spirals into the origin, in metres."""
