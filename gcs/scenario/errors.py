"""The one error type of every scenario, priority and mission file."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A malformed scenario, priority or mission file (one-line message; CLI exit code 2)."""

    def __init__(self, message: object = "") -> None:
        # one line whatever a file or field name holds: control characters are escaped
        text = str(message)
        super().__init__(
            "".join(c if c.isprintable() else repr(c)[1:-1] for c in text) if text else text
        )
