"""Sans-IO MAVLink protocol state machines: feed messages in, get messages to send out."""
