"""Swarm GCS: a MAVLink ground station that flies a swarm with the priority flocking law."""

__version__ = "0.1.0"
