"""comms/: the wire (messages, keys, faults, the surfacing protocol and its two drivers)."""
