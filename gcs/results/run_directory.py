"""Run directories: where one `gcs fly` / `gcs demo` invocation leaves its evidence.

Layout: ``<out>/<method>.tlog`` (every MAVLink packet both ways, one file per method flown)
and ``<out>/summary.json`` (a ``SummaryFile``: see ``gcs.results.summary_schema``). The
default ``runs/<UTC timestamp>/`` keeps runs from overwriting each other; ``summary.json`` is
written atomically (temp file + rename) so a reader never sees half an object.
"""

from __future__ import annotations

import json
import os
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from gcs.results.jsonable import jsonable

SUMMARY_NAME = "summary.json"


def default_run_dir(root: str | Path = "runs", now: datetime | None = None) -> Path:
    """``runs/<UTC timestamp>/``; a suffix is added if that name is already taken."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / stamp
    candidate = base
    k = 1
    while candidate.exists():
        candidate = base.with_name(f"{stamp}-{k}")
        k += 1
    return candidate


class RunDirectory:
    """One run's output folder: tlog paths per method and the summary file."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else default_run_dir()
        self.path.mkdir(parents=True, exist_ok=True)

    def tlog_path(self, method: str) -> Path:
        """Where the telemetry log of ``method`` goes (``<out>/<method>.tlog``)."""
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in method) or "run"
        return self.path / f"{safe}.tlog"

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY_NAME

    def write_summary(
        self, summary: dict[str, Any], scenario_path: str | Path | None = None
    ) -> Path:
        """Write ``summary.json`` atomically and return its path.

        With ``scenario_path`` the file also names the scenario flown (absolute), so a later
        ``gcs report`` of this run finds its origin and separation distances without being told.
        """
        if scenario_path is not None:
            summary = {**summary, "scenario_path": str(Path(scenario_path).resolve())}
        text = json.dumps(jsonable(summary), indent=2, allow_nan=False)
        fd, tmp = tempfile.mkstemp(prefix=".summary-", suffix=".json", dir=self.path)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text + "\n")
            os.replace(tmp, self.summary_path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return self.summary_path
