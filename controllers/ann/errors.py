"""The error a bad or mismatched checkpoint raises (a ValueError: bad input, exit code 2)."""


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or does not fit what the caller needs."""
