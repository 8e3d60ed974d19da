"""The ground station's own side of the wire: the setpoint and heartbeat messages it builds, and
the frames one read took, for the registry to apply at once (sans-IO)."""
