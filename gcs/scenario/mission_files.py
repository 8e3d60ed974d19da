"""QGroundControl mission files (`.plan` JSON and `QGC WPL 110` `.waypoints`) read and written.

Items are held as exactly the fields of MAVLink MISSION_ITEM_INT (params and z rounded to
float32, x/y as integers), so a mission parsed from a file, uploaded, and downloaded again can be
compared item by item with ``==``. Every malformed file raises ``ScenarioError`` with one line
naming the file and the line (``.waypoints``) or the JSON item (``.plan``).
"""

from __future__ import annotations

from pathlib import Path

from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_items import MissionPlan
from gcs.scenario.plan_format import format_plan, parse_plan
from gcs.scenario.waypoints_format import format_waypoints, parse_waypoints


def load_mission(path: str | Path) -> MissionPlan:
    """Read a ``.plan`` or ``.waypoints`` file (chosen by its suffix, else by its content)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: mission file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read mission file ({exc})") from None
    if path.suffix.lower() == ".plan":
        return parse_plan(text, path)
    if path.suffix.lower() in (".waypoints", ".txt", ".mission"):
        return parse_waypoints(text, path)
    if text.lstrip().startswith("{"):
        return parse_plan(text, path)
    return parse_waypoints(text, path)


def save_mission(plan: MissionPlan, path: str | Path) -> None:
    """Write ``plan`` as ``.plan`` or ``.waypoints`` according to the suffix of ``path``."""
    path = Path(path)
    if path.suffix.lower() == ".plan":
        path.write_text(format_plan(plan), encoding="utf-8")
    else:
        path.write_text(format_waypoints(plan), encoding="utf-8")
