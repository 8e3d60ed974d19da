"""What the ground station and the emulator share (the MAVLink wire format, the clock, the
point-mass physics); it imports neither of them, so both can stand on it."""
