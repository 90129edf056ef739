"""lcpipe: a data pipeline for RL research on automated lane changes."""

__version__ = "0.1.0"
