"""Ground station: the ``sailplane`` command (later: Zenoh bridge, station, sequences)."""
