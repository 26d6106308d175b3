"""``ares record``: everything on the bus into MCAP and Rerun (see docs/recorder.md)."""
