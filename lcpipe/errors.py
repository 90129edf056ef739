"""Typed errors. Library code raises these with a one-line message naming the file, the field and
the bad value; only ``cli.py`` turns them into a message and a non-zero exit."""


class LcpipeError(Exception):
    """Base of every error a user can cause with bad input."""


class ConfigError(LcpipeError):
    """A config file or override is malformed: unknown key, wrong type, out-of-range value."""


class DataFormatError(LcpipeError):
    """An MCAP shard or dataset manifest is corrupt, truncated, or of an unknown format version."""


class DatasetError(LcpipeError):
    """A dataset folder is missing, incomplete, or would be overwritten."""


class CheckpointError(LcpipeError):
    """A checkpoint is missing, unreadable, or does not match the requested settings."""


class TrainingError(LcpipeError):
    """Training cannot continue (for example a NaN or inf in the loss)."""
