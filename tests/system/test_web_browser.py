"""The web map in a real headless Chromium (selenium), against `gcs demo --web` and
`gcs report --web` run as processes on free loopback ports.

- a 5-drone demo: the page draws 5 drones that follow the telemetry (their final positions are
  the ones the flight ended with), and yield arrows during the paper's conflicts;
- a replay of that run's tlogs ends on the same final positions, both methods side by side;
- with --web-control, a command without the token is refused (403), one with it holds the swarm.

Skipped, saying why, where Chromium, chromedriver or selenium is missing.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.netutil import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "missions" / "paper-scenario-1"
REPORT_SHOT = Path("/tmp/web-screenshot.png")


def _chromium() -> tuple[str, str]:
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[test]')")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not browser or not driver:
        pytest.skip(
            "no headless Chromium here (apt-get install chromium chromium-driver): "
            f"chromium={browser}, chromedriver={driver}"
        )
    return browser, driver


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    binary, driver_path = _chromium()
    from selenium import webdriver
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = binary
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1500,1100"):
        opts.add_argument(arg)
    try:
        drv = webdriver.Chrome(options=opts, service=Service(driver_path))
    except WebDriverException as exc:
        pytest.skip(f"headless Chromium would not start: {str(exc).splitlines()[0]}")
    try:
        yield drv
    finally:
        drv.quit()


def _start(args: list[str], wait_for: str) -> tuple[subprocess.Popen[str], str, list[str]]:
    """Start the CLI, read stderr up to the map's start-up line; (process, URL, lines read)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if wait_for in line:
            url = re.search(r"http://\S+/", line)
            assert url, line
            return proc, url.group(0), seen
    proc.wait(10)
    raise AssertionError(f"no {wait_for!r} line from gcs {args}: {''.join(seen)}")


def _js(drv: Any, script: str) -> Any:
    return drv.execute_script(f"return {script}")


def _wait(drv: Any, script: str, proc: subprocess.Popen[str] | None = None) -> None:
    for _ in range(600):
        if _js(drv, script):
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"the page never got to: {script}")


def _drawn(drv: Any, method: str) -> dict[int, tuple[float, float]]:
    """Drone positions as the top view draws them (its SVG elements' data attributes)."""
    rows = _js(
        drv,
        f"""[...document.querySelectorAll('section[data-method="{method}"] svg.top g.drone')]
        .map(g => [+g.dataset.sysid, +g.dataset.x, +g.dataset.y])""",
    )
    return {int(s): (x, y) for s, x, y in rows}


def _save(drv: Any, path: Path) -> Path:
    drv.save_screenshot(str(path))
    print(f"\nweb map screenshot: {path}")
    return path


@pytest.fixture(scope="module")
def live_run(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One 5-drone demo (both methods) watched by the page from before the flight to the end."""
    tmp = tmp_path_factory.mktemp("web-live")
    out = tmp / "run"
    port = free_tcp_port()
    proc, url, _ = _start(
        ["demo", str(SCENARIO), "--speedup", "10", "--web", f"127.0.0.1:{port}",
         "--out", str(out), "--json"],
        "web map",
    )  # fmt: skip
    try:
        browser.get(url)
        shots: dict[str, Path] = {}
        distinct: set[tuple[Any, ...]] = set()
        clicked = False
        while proc.poll() is None:
            state = _js(browser, "{m: gcs.scene && gcs.scene.methods[0], last: gcs.last, "
                        "n: document.querySelectorAll('.yield').length, "
                        "flying: (gcs.phases.priority || []).includes('flying')}")  # fmt: skip
            if state["flying"] and not clicked:  # the paper's row of drone 5, mid-flight
                browser.find_element(
                    "css selector", 'section[data-method="priority"] tr[data-sysid="5"]'
                ).click()
                clicked = True
            for drones in (state["last"] or {}).values():
                distinct.add(tuple((d["x"], d["y"]) for d in drones))
            if state["n"] and state["m"] not in shots:  # one picture of each method's yields
                shots[state["m"]] = _save(browser, tmp / f"web-live-yields-{state['m']}.png")
            time.sleep(0.05)
        _, err = proc.communicate(timeout=60)
        _wait(browser, "!gcs.connected")  # the page saw the server go away (after the last frame)
        seen = _js(
            browser,
            "{last: gcs.last, yields: gcs.yieldsSeen, frames: gcs.frames, details: gcs.details,"
            " fetched: performance.getEntriesByType('resource').map(e => e.name),"
            " images: document.querySelectorAll('image').length}",
        )
        drawn = {m: _drawn(browser, m) for m in ("classic", "priority")}
        final_shot = _save(browser, tmp / "web-live-end.png")
    finally:
        if proc.poll() is None:
            proc.kill()
    shot = shots.get("priority") or shots.get("classic")
    if shot is not None:
        shutil.copyfile(shot, REPORT_SHOT)
    return {
        "url": url,
        "rc": proc.returncode,
        "stderr": err,
        "out": out,
        "seen": seen,
        "drawn": drawn,
        "distinct": len(distinct),
        "shot": shot or final_shot,
    }


@pytest.mark.timeout(240)
def test_live_page_follows_the_telemetry(live_run: dict[str, Any]) -> None:
    assert live_run["rc"] == 0, live_run["stderr"]
    assert live_run["shot"].exists()
    summary = json.loads((live_run["out"] / "summary.json").read_text())
    for method in ("classic", "priority"):
        drawn = live_run["drawn"][method]
        assert sorted(drawn) == [1, 2, 3, 4, 5], f"{method}: drones drawn {sorted(drawn)}"
        ends = {e["sysid"]: e["position_m"] for e in summary["flights"][method]["end_states"]}
        for sysid, (x, y) in drawn.items():
            ex, ey = ends[sysid][:2]
            assert abs(x - ex) < 0.05 and abs(y - ey) < 0.05, (method, sysid, (x, y), (ex, ey))
    assert live_run["distinct"] > 20, "the drones hardly moved on the page"
    assert live_run["seen"]["frames"] > 20


@pytest.mark.timeout(240)
def test_clicked_drone_shows_its_table_row_and_nothing_comes_from_outside(
    live_run: dict[str, Any],
) -> None:
    row = live_run["seen"]["details"]
    assert row and row["sysid"] == 5 and row["method"] == "priority", row
    for key in ("travel_distance_m", "real_distance_m", "real_time_s", "avoids", "arrived"):
        assert key in row, key
    fetched = live_run["seen"]["fetched"]
    assert fetched and all(u.startswith(live_run["url"]) for u in fetched), fetched
    assert live_run["seen"]["images"] == 0  # no tiles unless asked for


@pytest.mark.timeout(240)
def test_yield_arrows_during_the_papers_conflicts(live_run: dict[str, Any]) -> None:
    yields = live_run["seen"]["yields"]
    assert yields.get("priority", 0) >= 1, yields  # drones 2 and 5 give way in scenario 1
    assert yields.get("classic", 0) >= 1, yields  # in classic everybody avoids everybody


@pytest.mark.timeout(240)
def test_replay_reaches_the_same_final_positions(
    live_run: dict[str, Any], browser: Any, tmp_path: Path
) -> None:
    port = free_tcp_port()
    proc, url, _ = _start(
        ["report", str(live_run["out"]), "--web", f"127.0.0.1:{port}"], "web replay"
    )
    try:
        browser.get(url)
        _wait(browser, "gcs.ready === true", proc)
        assert _js(browser, "Object.keys(gcs.replay.runs).sort()") == ["classic", "priority"]
        assert len(browser.find_elements("css selector", "section.panel")) == 2  # side by side
        # drag the time slider to its end, as a user would
        slider = browser.find_element("id", "slider")
        browser.execute_script(
            "arguments[0].value = 1000; arguments[0].dispatchEvent(new Event('input'))", slider
        )
        assert _js(browser, "gcs.t") == pytest.approx(_js(browser, "gcs.tEnd"))
        for method in ("classic", "priority"):
            replayed = _drawn(browser, method)
            live = live_run["drawn"][method]
            assert sorted(replayed) == sorted(live)
            for sysid, (x, y) in live.items():
                rx, ry = replayed[sysid]
                assert abs(rx - x) < 0.1 and abs(ry - y) < 0.1, (method, sysid, (rx, ry), (x, y))
        browser.find_element(
            "css selector", 'section[data-method="priority"] tr[data-sysid="2"]'
        ).click()
        _wait(browser, "gcs.details && gcs.details.sysid === 2")
        row = _js(browser, "gcs.details")
        assert row["avoids"] > 0 and row["arrived"] is True  # the paper's table row
        browser.execute_script("gcs.seek(gcs.tEnd / 3)")
        _save(browser, tmp_path / "web-replay.png")
    finally:
        proc.terminate()
        proc.wait(20)


def _post(url: str, token: str | None) -> int:
    req = urllib.request.Request(url, method="POST", data=b"")
    if token is not None:
        req.add_header("X-GCS-Token", token)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


@pytest.mark.timeout(240)
def test_control_needs_the_token_and_holds_the_swarm(browser: Any, tmp_path: Path) -> None:
    out = tmp_path / "run"
    port = free_tcp_port()
    proc, url, lines = _start(
        ["demo", str(SCENARIO), "--method", "priority", "--speedup", "10",
         "--web", f"127.0.0.1:{port}", "--web-control", "--out", str(out), "--json"],
        "control ON",
    )  # fmt: skip
    token = re.search(r"token (\S+)", lines[-1])
    assert token, lines[-1]
    try:
        browser.get(url)  # without #token=: the user types it
        _wait(browser, "!document.getElementById('control-bar').hidden", proc)
        browser.find_element("id", "token").send_keys(token.group(1))
        _wait(
            browser,
            "(gcs.phases.priority || []).length === 5 && "
            "gcs.phases.priority.every(p => p === 'flying')",
            proc,
        )
        assert _post(f"{url}api/control/hold", None) == 403
        assert _post(f"{url}api/control/hold", "not-the-token") == 403
        browser.find_element("css selector", "#control-bar button[data-action=hold]").click()
        _wait(browser, "gcs.lastControl !== null")
        assert _js(browser, "gcs.lastControl.status") == 200
        _save(browser, tmp_path / "web-control.png")
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    flight = json.loads((out / "summary.json").read_text())["flights"]["priority"]
    assert flight["stopped"], err
    assert any("hold-all" in e for e in flight["events"])
    for end in flight["end_states"]:  # held in the air, not landed
        assert end["phase"] == "stopped" and end["armed"], end
        assert end["position_m"][2] > 0.2, end
    log = [json.loads(x) for x in (out / "web-control.log").read_text().splitlines()]
    assert [x["outcome"].split(":")[0] for x in log] == ["refused", "refused", "accepted"]
