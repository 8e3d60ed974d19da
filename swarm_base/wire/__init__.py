"""MAVLink 2 on the wire: encode, decode, CRC and signature checks of many packets at once,
and the events messages pymavlink's dialect lacks."""
