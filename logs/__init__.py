"""logs/: the record (MCAP writing, reading, salvage, the recorder, replay)."""
