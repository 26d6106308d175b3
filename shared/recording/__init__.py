"""Recording the bus: MCAP writing and recovery, Rerun logging and its default blueprint.

* :mod:`shared.recording.topics` — key -> message type, payload -> MCAP record (never raises)
* :mod:`shared.recording.mcap_sink` — chunked, time-bounded, rotating MCAP writer
* :mod:`shared.recording.recover` — rewrite an unfinished MCAP into a valid one
* :mod:`shared.recording.records` — the recorder's own record types (raw payloads, liveliness)
"""
