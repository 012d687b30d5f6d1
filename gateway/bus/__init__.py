"""The wire: DBC codecs, E2E counter and CRC, sequence checks, the state-array slots, bus load
and the emulator's truth frames."""
