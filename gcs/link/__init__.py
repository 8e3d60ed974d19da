"""MAVLink I/O: transports, live vehicle state, sans-IO protocol state machines."""
