"""Bytes to and from vehicles: connection strings, the Link base and its sockets, signing on
the wire, and the frames one read took."""
