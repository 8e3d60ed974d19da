"""The ground-station session over the links: the station, the live registry, the protocol
runner, autopilot profiles and what the station sends on its own."""
