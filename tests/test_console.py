"""The operator console against the firmware simulator: its guard (401/403, CSRF, a cross-site page refused), then a real headless Chromium watching a scene, pressing STOP and jogging a joint."""
from __future__ import annotations

import http.client
import http.server
import json
import logging
import shutil
import stat
import threading
import time
from pathlib import Path

import pytest

from seagr import _protocol as P
from seagr.board.blocking import BlockingLink
from seagr.board.link import Link
from seagr.records.log import InteractionLog
from polling import wait_until
from seagr.session.inputs import load_inputs
from seagr.session.session import Session
from seagr.session.settings import Settings
from seagr.sim.simulator import Simulator, exists

pytest.importorskip("starlette", reason="the console's web stack is not installed (make setup)")
from seagr.console.options import hooks_from, parse_address  # noqa: E402
from seagr.console.server import Console  # noqa: E402

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")
REPO = Path(__file__).resolve().parents[1]
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
PAGE_FIRST_MS = 4000  # the page is open before the scene's visitor walks up (as docs/ARCHITECTURE.md advises)


class Live:
    """A session on the simulator with a console, run on a thread (no keys, no control socket)."""

    def __init__(self, tmp: Path, console: Console, scene=None, trace: bool = False, delay_ms: int = 0) -> None:
        """delay_ms: the scene starts this much later (the sonar's walks and the camera alike), so that a browser
        that loads the page meanwhile does not share the two cores with the visitor's greeting."""
        from seagr.session.camera import LatestImage
        from seagr.session.perceiver import Perception
        self.console = console
        scenario, registry = (None, None)
        if scene is not None:
            scenario, registry = scene.write(tmp)
            lines = [ln.split(" ", 1) for ln in scenario.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
            scenario.write_text("".join(f"{int(at) + delay_ms} {cmd}\n" for at, cmd in lines
                                        if not cmd.startswith("quit")))  # the board stays
        self.sim = Simulator("native", scenario=scenario, trace=trace)
        inputs = load_inputs(str(registry) if registry else None, [], Settings())
        link = Link(self.sim.pty, reconnect=False)

        def scene_ms():
            """The scene's time: the firmware's, less the delay."""
            fw_ms = link.firmware_ms()
            return None if fw_ms is None or fw_ms < delay_ms else fw_ms - delay_ms
        frames = LatestImage(scene.camera(scene_ms)) if scene is not None else None
        perception = Perception("blazeface") if scene is not None else None
        self.log = InteractionLog(tmp / "log.jsonl")
        self.session = Session("test", link, inputs, self.log, images=frames, perception=perception, keys=False,
                               control=False, echo=lambda line: None, hooks=[console])
        self.session.start()

    def board(self, fn, *args):
        """A call on the session's link (through its loop, not through the console)."""
        return self.session.call(fn, *args)

    def flags(self) -> int:
        """The board's STATUS flags, asked over the session's link (not through the console)."""
        return int(self.board(self.session.link.status).flags)

    def close(self) -> None:
        """End the session and the simulator."""
        self.session.close()
        self.log.close()
        self.sim.stop()


def request(console: Console, method: str, path: str, headers: dict[str, str] | None = None,
            body: bytes | None = None) -> tuple[int, dict[str, str], bytes]:
    """One HTTP request to the console: (status, headers, body)."""
    conn = http.client.HTTPConnection("127.0.0.1", console.port, timeout=10)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        conn.close()


def post_headers(console: Console, **extra: str) -> dict[str, str]:
    """What the console's own page sends with a POST."""
    return {"Content-Type": "application/json", "X-CSRF-Token": console.csrf,
            "Origin": f"http://127.0.0.1:{console.port}", **extra}


def test_addresses_parse_and_any_other_address_needs_a_token():
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("80a", "host:", ":80", "[::1]80", "70000"):
        with pytest.raises(ValueError, match="--console"):
            parse_address(bad)
    assert Console("127.0.0.1", 0).token is None and Console("::1", 0).token is None
    import argparse
    asked = hooks_from(argparse.Namespace(console="127.0.0.1:0", console_preview="off", console_token=True))[0]
    asked._sock.close()
    assert asked.token and asked.preview_mode == "off"
    assert Console("0.0.0.0", 0).need_token and Console("192.0.2.7", 0).token


def test_a_port_in_use_is_said_before_the_link_opens():
    import argparse
    first = Console("127.0.0.1", 0)
    first.bind()
    try:
        args = argparse.Namespace(console=str(first.port), console_preview="blur")
        with pytest.raises(ValueError, match=f"--console 127.0.0.1:{first.port}: cannot listen there"):
            hooks_from(args)
    finally:
        first._sock.close()


@needs_fwsim
def test_the_guard_refuses_without_token_cross_site_and_without_csrf(tmp_path):
    console = Console("127.0.0.1", 0, token=True)  # as on any non-loopback address
    live = Live(tmp_path, console)
    try:
        assert console.token_path is not None and stat.S_IMODE(console.token_path.stat().st_mode) == 0o600
        assert console.token_path.read_text().strip() == console.token
        assert request(console, "GET", "/")[0] == 401
        assert request(console, "GET", "/api/state", {"Authorization": "Bearer wrong"})[0] == 401
        assert request(console, "GET", "/?token=wrong")[0] == 401
        # non-ASCII secrets are simply wrong (not a 500 with a traceback)
        assert request(console, "GET", "/?token=%C3%A9t%C3%A9")[0] == 401
        assert request(console, "GET", "/api/state", {"Authorization": "Bearer \u00e9t\u00e9"})[0] == 401
        assert request(console, "GET", "/", {"Cookie": f"seagr_console_{console.port}=\u00e9t\u00e9"})[0] == 401
        assert request(console, "POST", "/api/operator/stop", {**post_headers(console), "X-CSRF-Token": "\u00e9t\u00e9",
                                                               "Authorization": f"Bearer {console.token}"})[0] == 403
        status, headers, _ = request(console, "GET", f"/?token={console.token}")
        assert status == 303 and headers["location"] == "/"
        assert "httponly" in headers["set-cookie"].lower() and "samesite=strict" in headers["set-cookie"].lower()
        cookie = headers["set-cookie"].split(";")[0]
        status, _, body = request(console, "GET", "/", {"Cookie": cookie})
        assert status == 200 and console.csrf.encode() in body
        auth = {"Authorization": f"Bearer {console.token}"}
        assert request(console, "POST", "/api/operator/stop", {**auth, "Content-Type": "application/json"})[0] == 403
        assert request(console, "POST", "/api/operator/stop", {**post_headers(console), **auth,
                                                               "Origin": "http://evil.example"})[0] == 403
        assert request(console, "POST", "/api/operator/stop", {**post_headers(console), **auth,
                                                               "Sec-Fetch-Site": "cross-site"})[0] == 403
        assert request(console, "POST", "/api/operator/stop", post_headers(console))[0] == 401
        assert request(console, "GET", "/api/operator/stop", auth)[0] == 405, "state changes only by POST"
        assert not live.flags() & P.StatusFlag.LATCHED, "no refused request reached the board"
        status, _, body = request(console, "POST", "/api/operator/stop", {**post_headers(console), **auth})
        assert status == 200 and json.loads(body)["answer"].startswith("ok: STOP latched")
        assert live.flags() & P.StatusFlag.LATCHED
    finally:
        live.close()
    assert not console.token_path.exists(), "the token file goes with the console"


@needs_fwsim
def test_loopback_console_refuses_a_rebound_host_name_and_writes_no_token(tmp_path):
    import re

    from starlette.responses import PlainTextResponse
    from starlette.routing import Route

    from seagr.console.app import Page
    console = Console("127.0.0.1", 0)
    extra = tmp_path / "venue.html"
    extra.write_text('<html><meta name="csrf-token" content="{{csrf}}"><nav>{{nav}}</nav>venue page</html>')
    console.pages.append(Page("Venue", "/venue", extra,
                              lambda c: [Route("/api/venue", lambda request: PlainTextResponse("venue api"))]))
    live = Live(tmp_path, console)
    try:
        status, _, body = request(console, "GET", "/venue")
        assert status == 200 and b"venue page" in body and console.csrf.encode() in body
        assert b'href="/calibrate"' in body and b'href="/venue"' in body, "every page is in the navigation"
        assert request(console, "GET", "/api/venue")[2] == b"venue api"
        assert request(console, "GET", "/api/venue", {"Host": "attacker.example"})[0] == 403, "the guard covers added pages"
        for path in ("/", "/calibrate", "/static/console.js", "/static/live.js", "/static/calibrate.js",
                     "/static/console.css"):
            status, _, body = request(console, "GET", path)
            assert status == 200, path
            links = re.findall(rb'(?:src|href)="([^"]+)"', body) + re.findall(rb"https?://[^\s\"')]+", body)
            assert all(u.startswith(b"/") for u in links), f"{path} loads only from the console itself: {links}"
        assert console.token is None and console.token_path is None
        assert request(console, "GET", "/", {"Host": f"localhost:{console.port}"})[0] == 200
        assert request(console, "GET", "/", {"Host": f"attacker.example:{console.port}"})[0] == 403
        assert request(console, "POST", "/api/operator/stop", {"Content-Type": "application/json"})[0] == 403
        assert request(console, "POST", "/api/calibration/save", {"Content-Type": "application/json"})[0] == 403
        for bad in (b"[" * 30_000 + b"]" * 30_000, b'{"d_min_mm": ' + b"9" * 5000 + b"}"):
            status, _, body = request(console, "POST", "/api/calibration/gate", post_headers(console), bad)
            assert status == 400 and b"must be a JSON object" in body, (status, body[:200])
        assert not live.flags() & P.StatusFlag.LATCHED
        status, headers, body = request(console, "GET", "/api/state")
        state = json.loads(body)
        assert status == 200 and headers["cache-control"] == "no-store"
        assert state["link"]["state"] == "up" and state["d_min_mm"] == 500 and state["d_max_mm"] == 2500
        assert request(console, "GET", "/preview.jpg")[0] == 404, "no camera, no preview"
        assert request(console, "GET", "/static/console.js")[0] == 200
        assert not logging.getLogger("uvicorn").propagate, "uvicorn's records are counted by the console meanwhile"
    finally:
        live.close()
    assert logging.getLogger("uvicorn").propagate, "given back at close"


# --- in a real browser -----------------------------------------------------------------------------

def chromium():
    """Debian's headless Chromium through Debian's chromedriver (no Selenium Manager); skip only when it cannot start."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (make setup)")
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.chrome.service import Service
    if not (shutil.which(CHROMIUM) and shutil.which(CHROMEDRIVER)):
        pytest.skip(f"{CHROMIUM} or {CHROMEDRIVER} missing (apt-get install chromium chromium-driver; make setup does)")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1300,1500",
                "--disable-gpu", "--no-first-run", "--disable-extensions"):
        options.add_argument(arg)
    try:
        return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    except WebDriverException as exc:
        pytest.skip(f"headless chromium cannot start here: {exc.msg}")


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module's tests."""
    driver = chromium()
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


def wait_for(driver, predicate, timeout_s: float, what: str):
    """Poll predicate(driver) until it is truthy; its value (fails naming what was awaited)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate(driver)
        if value:
            return value
        time.sleep(0.2)
    answer = driver.find_elements("id", "answer")
    raise AssertionError(f"not within {timeout_s} s: {what}" + (f" (the page says {answer[0].text!r})" if answer else ""))


def text(driver, element_id: str) -> str:
    """An element's text on the page."""
    return driver.find_element("id", element_id).text


def head_pulses(sim: Simulator, since: int) -> list[int]:
    """The head servo's traced pulses since trace line number since."""
    return [int(x.split()[4]) for x in sim.trace()[since:] if x.startswith("T ") and x.split()[2:4] == ["servo", "0"]]


@needs_fwsim
def test_the_page_follows_a_scene_live_stops_the_board_and_jogs_a_joint(tmp_path, browser):
    from selenium.webdriver.support.ui import Select

    from seagr.sim.scene import short_scene
    console = Console("127.0.0.1", 0)
    live = Live(tmp_path, console, scene=short_scene(), trace=True, delay_ms=PAGE_FIRST_MS)
    try:
        browser.get(console.url)
        assert browser.title == "SEAGR console"
        wait_for(browser, lambda d: text(d, "link").startswith("up"), 30, "link up on the page")
        first = int(wait_for(browser, lambda d: d.find_element("tag name", "body").get_attribute("data-version"), 30,
                             "a first state"))
        wait_for(browser, lambda d: "japan" in text(d, "feed") and "bow" in text(d, "feed"), 60,
                 "the greeting in the feed")
        assert int(browser.find_element("tag name", "body").get_attribute("data-version")) > first, "state updated live"
        row = text(browser, "feed")
        assert "1.00" in row and "normal" in row and " ms" in row, row
        assert "visits 1" in text(browser, "counters") and "greeted (GREET sent) 1" in text(browser, "counters")
        assert "e-stop loop" in browser.find_element("id", "legend").text or "D7" in text(browser, "legend")
        assert wait_for(browser, lambda d: d.execute_script(
            "return document.getElementById('preview').naturalWidth"), 30, "a preview frame in the page") == 640
        assert console.tap is not None and console.tap.encoded > 0 and console.viewers >= 1
        Path(REPO / "build").mkdir(exist_ok=True)
        browser.save_screenshot(str(REPO / "build" / "console.png"))
        wait_for(browser, lambda d: text(d, "gate") == "idle", 40, "the visitor gone (gate idle)")

        browser.find_element("id", "stop").click()
        wait_for(browser, lambda d: "STOP latched" in text(d, "answer"), 30, "the STOP answer")
        assert live.flags() & P.StatusFlag.LATCHED, "the board's STATUS says latched"
        wait_for(browser, lambda d: text(d, "latched") == "stopped: nothing moves until RESUME", 30, "the page shows the latch")
        browser.find_element("id", "resume").click()
        wait_for(browser, lambda d: "resumed" in text(d, "answer"), 30, "the RESUME answer")
        assert not live.flags() & P.StatusFlag.LATCHED

        browser.get(console.url + "calibrate")
        wait_for(browser, lambda d: d.find_element("tag name", "body").get_attribute("data-loaded"), 30, "joints read")
        Select(browser.find_element("id", "joint")).select_by_value("head")
        neutral = live.board(live.session.link.config_get, P.ConfigKey.SERVO_NEUTRAL_US, P.Servo.HEAD)
        since = len(live.sim.trace())
        browser.find_element("css selector", "[data-step='50']").click()
        wait_for(browser, lambda d: f"head at {neutral + 50}" in text(d, "answer"), 30, "the jog's answer")
        assert wait_for(browser, lambda d: neutral + 50 in head_pulses(live.sim, since), 30,
                        "the simulator's head servo at neutral + 50 us")
        assert max(head_pulses(live.sim, since)) == neutral + 50, "within the step asked"
        browser.find_element("id", "done").click()
        wait_for(browser, lambda d: f"head back at {neutral}" in text(d, "answer"), 30, "back to neutral")
        wait_for(browser, lambda d: d.find_element("tag name", "body").get_attribute("data-busy") == "", 30,
                 "the page has read the board again")
        assert live.board(live.session.link.config_get, P.ConfigKey.SERVO_NEUTRAL_US, P.Servo.HEAD) == neutral

        browser.find_element("id", "d_min_mm").clear()
        browser.find_element("id", "d_min_mm").send_keys("600")
        browser.find_element("id", "apply-gate").click()
        wait_for(browser, lambda d: "gate 600..2500 mm" in text(d, "answer"), 30, "d_min set")
        assert live.board(live.session.link.config_get, P.ConfigKey.D_MIN_MM) == 600
        # The answer shows before the page has read the board again (which refills the fields): wait for it.
        wait_for(browser, lambda d: d.find_element("tag name", "body").get_attribute("data-busy") == "", 30, "idle page")
        browser.find_element("id", "d_max_mm").clear()
        browser.find_element("id", "d_max_mm").send_keys("500")
        browser.find_element("id", "apply-gate").click()
        wait_for(browser, lambda d: "refused" in text(d, "answer") and "allows" in text(d, "answer"), 30,
                 "an impossible d_max refused, naming the range")
        assert live.board(live.session.link.config_get, P.ConfigKey.D_MAX_MM) == 2500
        wait_for(browser, lambda d: d.find_element("tag name", "body").get_attribute("data-busy") == "", 30, "idle page")
        browser.find_element("id", "save").click()
        wait_for(browser, lambda d: "saved to EEPROM" in text(d, "answer"), 30, "saved")
    finally:
        live.close()


@needs_fwsim
def test_a_cross_site_page_in_the_browser_cannot_stop_the_robot(tmp_path, browser):
    console = Console("127.0.0.1", 0)
    live = Live(tmp_path, console)
    target = f"http://127.0.0.1:{console.port}/api/operator/stop"
    attack = (f'<html><body><form id="f" method="POST" action="{target}" enctype="text/plain">'
              f'<input name="x" value="1"></form><script>'
              f'fetch("{target}", {{method: "POST", mode: "no-cors", body: "{{}}"}});'
              f'document.getElementById("f").submit();</script></body></html>').encode()

    class Attacker(http.server.BaseHTTPRequestHandler):
        """Another origin (another port) serving a page that tries to STOP the robot."""

        def do_GET(self):
            """The attacking page, whatever the path."""
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(attack)

        def log_message(self, *args):
            """Quiet."""

    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Attacker)
    threading.Thread(target=site.serve_forever, daemon=True).start()
    try:
        browser.get(f"http://127.0.0.1:{site.server_address[1]}/")
        wait_for(browser, lambda d: d.current_url.startswith(target), 30, "the form posted to the console")
        assert "refused: cross-site request" in browser.page_source
        time.sleep(0.5)
        assert not live.flags() & P.StatusFlag.LATCHED, "the board was not stopped by another site"
    finally:
        site.shutdown()
        live.close()


# --- privacy of the preview ----------------------------------------------------------------------------

def sharpness(img, box, inset: float = 0.15) -> float:
    """The variance of the Laplacian inside a face box (shrunk by inset): high for a face, near 0 once blurred."""
    import cv2
    dx, dy = int(box.w * inset), int(box.h * inset)
    roi = img[box.y + dy:box.y + box.h - dy, box.x + dx:box.x + box.w - dx]
    return float(cv2.Laplacian(cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())


def tracked(frame, consent: bool):
    """A real VisitorTracker fed the frame a few times under a consent answer; its faces and badges now."""
    from seagr.perception import VisitorTracker
    tracker = VisitorTracker(lambda badge_id: consent)
    for _ in range(4):
        tracker.update(frame)
    return tracker


def camera_images(images, n: int) -> None:
    """Until the camera has delivered n more images (the positive event before asserting that nothing was encoded)."""
    seen, _ = images.next(0, 0.0)
    for _ in range(n):
        seen, image = images.next(seen, 5.0)
        assert image is not None, "the camera delivers"


def test_faces_without_consent_are_blurred_and_images_are_encoded_only_while_watched():
    import itertools

    import cv2
    import numpy as np

    from seagr.console.preview import ImageTap, render
    from seagr.session.camera import LatestImage
    from seagr.sim.scene import demo_scene
    frame = demo_scene().render(13500)  # the second visitor (no consent to face analysis) at 1.4 m
    declined = tracked(frame, consent=False)
    faces, badges, age_s = declined.faces_now()
    assert faces and age_s < 1.0 and not any(consent for _, consent, _ in faces)
    box = faces[0][0]
    before = sharpness(frame, box)
    assert before > 50, "a face has detail to lose"
    assert sharpness(render(frame, faces, badges), box) < before / 20, "the face without consent is blurred"
    agreed = tracked(frame, consent=True)
    shown = render(frame, *agreed.faces_now()[:2])
    b = agreed.faces_now()[0][0][0]
    assert np.array_equal(shown[b.y + 5:b.y + b.h - 5, b.x + 5:b.x + b.w - 5],
                          frame[b.y + 5:b.y + b.h - 5, b.x + 5:b.x + b.w - 5]), "a consenting face is shown as it is"
    whole = render(frame, None, [])
    assert sharpness(whole, box) < before / 20, "without face tracking the whole picture is blurred"
    assert sharpness(render(frame, [], []), box) < before / 20, "a face the tracker missed is blurred too"
    badge = agreed.faces_now()[1][0][0]  # a printed badge has detail, and is no face
    assert sharpness(shown, badge) < sharpness(frame, badge) / 10, "only the consenting face is shown sharp"
    late = time.monotonic() + 0.5  # the tracker's boxes half a second old: a face may have moved out of them
    assert ImageTap(None, lambda: agreed)._faces(late)[0] is None, "old boxes show nothing sharp"

    frames = LatestImage(itertools.repeat(frame), pace_fps=30)
    feeding = threading.Event()

    def feed():
        """Keep the tracker fresh, as the orchestrator's frame loop does."""
        while not feeding.is_set():
            declined.update(frame)
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    tap = ImageTap(frames, lambda: declined)
    try:
        camera_images(frames, 10)
        assert tap.encoded == 0 and tap.jpeg is None, "nothing is encoded while nobody watches"
        tap.attach()
        seq, jpeg = tap.wait_newer(0, 5.0)
        assert jpeg is not None and jpeg[:2] == b"\xff\xd8"
        picture = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert sharpness(picture, box) < before / 10, "the JPEG that leaves the host has the face blurred"
        tap.detach()
        assert wait_until(lambda: tap._thread is None, 3.0) and tap.jpeg is None, "the encoder stops with the last viewer"
        count = tap.encoded
        camera_images(frames, 10)
        assert tap.encoded == count, "nor after the last viewer went"
    finally:
        feeding.set()
        feeder.join(2.0)
        tap.close()
        frames.stop()


@needs_fwsim
def test_run_console_serves_the_session_and_its_stop_reaches_the_board(tmp_path):
    import re
    import signal

    import cv2
    from hostproc import Host

    from seagr.sim.scene import background
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0001.jpg"), background())
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", folder, "--no-voice", "--log", tmp_path / "run.jsonl",
                   "--console", "127.0.0.1:0", "--on-exit", "standalone")  # the exit sends no STOP of its own
        try:
            line = run.wait_for("console on http://127.0.0.1:")
            port = int(re.search(r"console on http://127\.0\.0\.1:(\d+)/", line).group(1))
            run.wait_for("run: link up")
            page = Console("127.0.0.1", port)  # only for its address and the request helpers
            status, _, body = request(page, "GET", "/")
            csrf = re.search(rb'name="csrf-token" content="([^"]+)"', body).group(1).decode()
            assert status == 200 and b"SEAGR console" in body
            status, _, body = request(page, "POST", "/api/operator/stop", {
                "Content-Type": "application/json", "X-CSRF-Token": csrf, "Origin": f"http://127.0.0.1:{port}"})
            assert status == 200, body
            run.wait_for("console: STOP sent")
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            assert "Traceback" not in run.output()
        finally:
            run.close()
        link = BlockingLink(sim.pty, reconnect=False)
        try:
            link.open()
            assert link.status().flags & P.StatusFlag.LATCHED
        finally:
            link.close()


def test_run_check_refuses_a_console_address_it_cannot_use():
    from hostproc import host
    p = host("run", "--check", "--no-voice", "--video", str(REPO / "docs" / "console.png"), "--console", "80a")
    assert p.returncode == 1 and "--console '80a': the port must be a number 0..65535" in p.stdout, p.stdout + p.stderr


def test_the_state_shows_the_record_stream_and_the_folds_counters_start_again_each_day():
    from seagr import records as R
    from seagr.console.state import ConsoleState
    from seagr.records.summary import SummaryFold
    wall = ["2026-12-15T23:59:58.000+01:00"]
    bus = R.RecordBus(wall=lambda: wall[0])
    fold = SummaryFold(keep_visits=False)  # as the session's orchestrator subscribes it: inline, first
    bus.subscribe("summary", fold.add_record, inline=True)
    state = ConsoleState(fold)
    bus.subscribe("console", state.add, inline=True)
    bus.publish(R.StatusSample(gate="idle", distance_mm=3000, flags=int(P.StatusFlag.HOST_ONLINE)))
    bus.publish(R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1400))
    bus.publish(R.VisitStarted(visit=1, distance_mm=1400))
    bus.publish(R.DecisionMade(culture="japan", gesture="bow", alpha=1.0, beta=1.0, tone="normal", emotion="relaxed"))
    bus.publish(R.GreetSent(greet_ms=3.5))
    bus.publish(R.BoardEvent(event="fallback_used", detail=int(P.FallbackReason.TIMEOUT), gate="greeting"))
    s = state.snapshot()
    assert s["counters"]["visits"] == 1 and s["counters"]["greeted"] == 1 and s["counters"]["fallbacks"] == 1
    fallback, greeting = s["feed"]
    assert greeting["culture"] == "japan" and greeting["latency_ms"] == 3.5 and not greeting["fallback"]
    assert fallback["fallback"] and "timeout" in fallback["outcome"]
    assert s["sonar"][0][1] == 3000 and s["gate"] == "greeting" and s["day"] == "2026-12-15"
    bus.publish(R.BoardEvent(event="estop_open", gate="stopped"))
    assert state.snapshot()["estop_open"] and state.snapshot()["stop"]["level"] == "bad"
    bus.publish(R.BoardEvent(event="estop_released", gate="idle"))
    assert not state.snapshot()["estop_open"] and state.snapshot()["stop"] == {"text": "running", "level": "good"}
    bus.publish(R.StatusSample(gate="stopped", flags=int(P.StatusFlag.LATCHED | P.StatusFlag.SENSOR_FAULT)))
    s = state.snapshot()
    assert s["latched"] and s["sensor"] == "fault" and not s["host_online"]
    assert s["stop"] == {"text": "stopped: nothing moves until RESUME", "level": "bad"}
    bus.publish(R.GreetRefused(error="GREET refused: stopped"))
    assert state.snapshot()["counters"]["refused"] == 1
    wall[0] = "2026-12-16T00:00:01.000+01:00"
    bus.publish(R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1400))
    bus.publish(R.VisitStarted(visit=2))
    s = state.snapshot()
    assert s["day"] == "2026-12-16" and s["counters"]["visits"] == 1 and s["counters"]["greeted"] == 0
    assert s["counters"]["refused"] == 0 and fold.summary()["greets_failed"] == 1, "today's counters, not the run's"
    assert len(s["feed"]) == 3, "the feed keeps the last greetings across midnight"


def test_the_stop_and_estop_tiles_say_what_holds_the_robot_and_what_restarts_it():
    """CONTRACT.md's states as the board tells them (STATUS flags, EVENTs): e-stop open, released but waiting for a
    RESUME, STOP latched, a wiring warning, running; never green "running" while anything holds the robot."""
    from seagr import records as R
    from seagr.console.state import ConsoleState
    bus = R.RecordBus()
    state = ConsoleState()
    bus.subscribe("console", state.add, inline=True)
    F = P.StatusFlag

    def tiles(flags=None, **event):
        """The two tiles after one STATUS (flags) or one EVENT."""
        bus.publish(R.StatusSample(gate="idle", flags=int(F.HOST_ONLINE | flags)) if flags is not None
                    else R.BoardEvent(**event))
        s = state.snapshot()
        return s["estop"]["text"], s["stop"]["text"], s["stop"]["level"]
    assert tiles(F(0)) == ("closed", "running", "good")
    assert tiles(event="estop_open", gate="stopped", detail=int(P.StopReason.ESTOP)) == (
        "OPEN: stopped", "e-stop open: stopped; close the loop, then RESUME", "bad")
    assert tiles(event="stopped", gate="stopped", detail=int(P.StopReason.ESTOP))[2] == "bad"
    assert not state.snapshot()["latched"], "the e-stop's stop is no host latch"
    assert tiles(event="estop_released", gate="stopped") == ("closed", "stopped: press RESUME to restart", "bad")
    assert tiles(F.RESUME_NEEDED) == ("closed", "stopped: press RESUME to restart", "bad")
    assert tiles(F.RESUME_NEEDED | F.ESTOP_OPEN)[1].startswith("e-stop open"), "the open loop comes first"
    assert tiles(F.RESUME_NEEDED)[1] == "stopped: press RESUME to restart"
    assert tiles(event="resumed", gate="idle", detail=int(P.ResumeReason.HOST)) == ("closed", "running", "good")
    assert tiles(event="stopped", gate="stopped", detail=int(P.StopReason.HOST)) == (
        "closed", "stopped: nothing moves until RESUME", "bad")
    assert tiles(F.LATCHED | F.RESUME_NEEDED)[1] == "stopped: press RESUME to restart"
    assert tiles(event="resumed", gate="idle", detail=int(P.ResumeReason.AUTO))[1] == "running"
    wiring = "e-stop wiring: the loop opens now and then; check it"
    assert tiles(event="estop_wiring", gate="idle") == (wiring, f"running; {wiring}", "warn")
    assert any(wiring in n for n in state.snapshot()["notices"]), "the warning is in the notices too"
    assert tiles(F.ESTOP_WIRING | F.LATCHED) == (wiring, "stopped: nothing moves until RESUME", "bad")
    assert tiles(F(0)) == ("closed", "running", "good"), "the flag gone (10 s without a glitch): the warning goes"
    assert state.snapshot()["board_wall_ms"] > time.time() * 1000 - 60_000, "when the board last spoke, for the page"


@needs_fwsim
def test_preview_off_serves_no_picture_at_all(tmp_path):
    from seagr.sim.scene import short_scene
    console = Console("127.0.0.1", 0, preview=False)
    live = Live(tmp_path, console, scene=short_scene())
    try:
        assert console.tap is None
        assert request(console, "GET", "/preview.mjpg")[0] == 404 and request(console, "GET", "/preview.jpg")[0] == 404
        assert json.loads(request(console, "GET", "/api/legend")[2])["preview"] == "off"
    finally:
        live.close()


@needs_fwsim
def test_a_token_console_works_in_the_browser_from_the_printed_address(tmp_path, browser):
    console = Console("127.0.0.1", 0, token=True)
    live = Live(tmp_path, console)
    try:
        browser.delete_all_cookies()
        browser.get(console.url)
        assert "token required" in browser.page_source
        browser.get(f"{console.url}?token={console.token}")
        assert browser.current_url == console.url, "the token leaves the address bar"
        wait_for(browser, lambda d: text(d, "link").startswith("up"), 30, "the live state over the token cookie")
        browser.find_element("id", "stop").click()
        wait_for(browser, lambda d: "STOP latched" in text(d, "answer"), 30, "the STOP answer")
        assert live.flags() & P.StatusFlag.LATCHED
    finally:
        live.close()


@needs_fwsim
def test_demo_console_serves_while_the_scene_runs(tmp_path):
    import re
    import urllib.request

    from hostproc import Host
    demo = Host("demo", "--short", "--no-voice", "--out", tmp_path, "--console", "127.0.0.1:0")
    try:
        line = demo.wait_for("demo: console on http://127.0.0.1:")
        url = re.search(r"(http://127\.0\.0\.1:\d+/)", line).group(1)
        demo.wait_for("demo: link up")
        with urllib.request.urlopen(url + "api/state", timeout=10) as r:
            assert json.loads(r.read())["link"]["state"] == "up"
        assert demo.finish(60) == 0, demo.output()
        assert "greeting 1: bow for culture japan" in demo.output() and "Traceback" not in demo.output()
    finally:
        demo.close()


@needs_fwsim
def test_stop_answers_while_every_preview_thread_waits_for_a_frame(tmp_path):
    """Sixty browsers wait on a camera that gives no image (each holds a wait of 3 s): STOP still answers before any of them."""
    from seagr.session.camera import LatestImage
    stalled = threading.Event()

    def camera():
        """A camera that never delivers a frame (until the test ends)."""
        stalled.wait()
        return
        yield

    console = Console("127.0.0.1", 0)
    sim = Simulator("native")
    inputs = load_inputs(None, [], Settings())
    log = InteractionLog(tmp_path / "log.jsonl")
    session = Session("test", Link(sim.pty, reconnect=False), inputs, log, images=LatestImage(camera()), keys=False,
                      control=False, echo=lambda line: None, hooks=[console])
    done: list[float] = []
    viewers: list[threading.Thread] = []
    try:
        session.start()
        assert console.tap is not None

        def watch():
            """One browser asking for the newest picture."""
            try:
                request(console, "GET", "/preview.jpg")
            except OSError:
                pass  # the console closed first
            done.append(time.monotonic())
        viewers += [threading.Thread(target=watch, daemon=True) for _ in range(60)]
        for v in viewers:
            v.start()
        assert wait_until(lambda: console.tap.viewers >= 40, 5.0), "the preview waits have begun"
        status, _, body = request(console, "POST", "/api/operator/stop", post_headers(console))
        answered = time.monotonic()
        assert status == 200 and json.loads(body)["answer"].startswith("ok: STOP latched"), body
        assert not [t for t in done if t < answered], "STOP waited behind a preview"
        assert session.call(session.link.status).flags & P.StatusFlag.LATCHED
    finally:
        stalled.set()
        session.close()  # the console goes first: every preview wait ends
        log.close()
        sim.stop()
    for v in viewers:
        v.join(10.0)


# --- never stale green ---------------------------------------------------------------------------------

TILES_JS = """return [...document.querySelectorAll('.tile')].map(t => [t.querySelector('b').id,
    t.classList.contains('stale'), t.textContent])"""


def tiles_stale(driver) -> list[tuple[str, bool, str]]:
    """Each tile of the live page: (id, whether it has the stale class, its whole text)."""
    return [tuple(t) for t in driver.execute_script(TILES_JS)]


def all_stale(driver) -> bool:
    """Every tile greyed and saying since when it has no data."""
    tiles = tiles_stale(driver)
    return len(tiles) == 7 and all(stale and "no data since" in words for _, stale, words in tiles)


def all_live(driver) -> bool:
    """No tile stale, the link up."""
    tiles = tiles_stale(driver)
    return len(tiles) == 7 and not any(stale or "no data since" in words for _, stale, words in tiles) and \
        text(driver, "link").startswith("up")


def run_with_console(tmp_path: Path, sim: Simulator, address: str, nofile: int | None = None):
    """seagr-host run --console against the simulator (an image folder for a camera, no voice); with nofile, under
    that RLIMIT_NOFILE (as a default Linux login's 1024); (the Host, the console's port)."""
    import re
    import resource

    import cv2
    from hostproc import Host

    from seagr.sim.scene import background
    folder = tmp_path / "frames"
    folder.mkdir(exist_ok=True)
    cv2.imwrite(str(folder / "f0001.jpg"), background())
    before = resource.getrlimit(resource.RLIMIT_NOFILE)
    if nofile is not None:  # the child inherits it; this process opens only the child's pipe meanwhile
        resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, before[1]))
    try:
        run = Host("run", "--port", sim.pty, "--video", folder, "--no-voice", "--log", tmp_path / "run.jsonl",
                   "--console", address, "--on-exit", "standalone")
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, before)
    try:
        line = run.wait_for("console on http://127.0.0.1:")
        run.wait_for("run: link up")
    except AssertionError:
        run.close()
        raise
    return run, int(re.search(r"console on http://127\.0\.0\.1:(\d+)/", line).group(1))


def stale_after(browser, signalled_wall_s: float) -> float:
    """Wait (generously, for a busy machine) until every tile is stale; how long after signalled_wall_s the page
    turned stale, by its own clock (the page notes the moment in data-stale-at)."""
    wait_for(browser, all_stale, 30, "every tile stale, saying since when")
    assert browser.find_element("tag name", "body").get_attribute("data-stale") == "stream"
    return int(browser.find_element("tag name", "body").get_attribute("data-stale-at")) / 1000 - signalled_wall_s


@needs_fwsim
def test_every_tile_goes_stale_within_2_s_when_the_host_stops_or_dies_and_live_again_when_it_is_back(tmp_path, browser):
    """A host frozen (SIGSTOP: the stream open but silent, only the page's watchdog can tell) and a host killed
    (SIGKILL: the stream broken): within 2 s every tile is greyed with "no data since HH:MM:SS"; SIGCONT, or a new
    host on the same port, makes them live again."""
    import os
    import re
    import signal
    with Simulator("native", reset_on_open=False) as sim:
        run, port = run_with_console(tmp_path, sim, "127.0.0.1:0")
        again = None
        try:
            browser.get(f"http://127.0.0.1:{port}/")
            wait_for(browser, all_live, 30, "live tiles, link up")
            assert text(browser, "latched") == "running" and "live: state" in text(browser, "live")
            os.kill(run.proc.pid, signal.SIGSTOP)
            frozen = time.time()
            late = stale_after(browser, frozen)
            assert late <= 2.0, f"stale {late:.2f} s after the host froze"
            since = re.findall(r"no data since (\d\d):(\d\d):(\d\d)", " ".join(w for _, _, w in tiles_stale(browser)))
            assert len(since) == 7, "each tile says since when"
            shown = browser.execute_script("const d = new Date(); return [d.getHours(), d.getMinutes(), d.getSeconds()]")
            assert abs((int(since[0][0]) * 3600 + int(since[0][1]) * 60 + int(since[0][2]))
                       - (shown[0] * 3600 + shown[1] * 60 + shown[2])) % 86400 <= 30, "in the browser's local time"
            assert "no data since" in text(browser, "live") and "stale" in browser.find_element(
                "id", "sonar").get_attribute("class"), "the footer and the plot say it too"
            os.kill(run.proc.pid, signal.SIGCONT)
            wait_for(browser, all_live, 30, "live again after SIGCONT")
            os.kill(run.proc.pid, signal.SIGKILL)
            killed = time.time()
            late = stale_after(browser, killed)
            assert late <= 2.0, f"stale {late:.2f} s after the host was killed"
            run.proc.wait(10)
            again, port2 = run_with_console(tmp_path, sim, f"127.0.0.1:{port}")
            assert port2 == port
            wait_for(browser, all_live, 30, "live again with a new host on the same port")
            again.proc.send_signal(signal.SIGINT)
            assert again.finish() == 0 and "Traceback" not in again.output()
        finally:
            if run.proc.poll() is None:
                os.kill(run.proc.pid, signal.SIGCONT)
            run.close()
            if again is not None:
                again.close()


@needs_fwsim
def test_the_estop_and_stop_tiles_in_the_browser_follow_the_board(tmp_path, browser):
    """The simulator's e-stop loop opened and closed, and STOP from the page: the tiles say what holds the robot and what
    restarts it, never green "running" while it is held."""
    console = Console("127.0.0.1", 0)
    live = Live(tmp_path, console)

    def tile(d):
        """The STOP tile's words and class."""
        el = d.find_element("id", "latched")
        return el.text, el.get_attribute("class")
    try:
        browser.get(console.url)
        wait_for(browser, lambda d: tile(d) == ("running", "good") and text(d, "estop") == "closed", 30, "running")
        live.sim.send("estop open")
        wait_for(browser, lambda d: tile(d)[0].startswith("e-stop open") and tile(d)[1] == "bad", 30, "e-stop open, red")
        assert text(browser, "estop") == "OPEN: stopped"
        live.sim.send("estop closed")
        assert wait_until(lambda: not live.flags() & P.StatusFlag.ESTOP_OPEN, 30), "the board saw the loop closed"
        if live.flags() & P.StatusFlag.RESUME_NEEDED:  # CONTRACT.md 3: the board waits for a RESUME
            wait_for(browser, lambda d: tile(d) == ("stopped: press RESUME to restart", "bad"), 30, "RESUME needed")
            browser.find_element("id", "resume").click()
        wait_for(browser, lambda d: tile(d) == ("running", "good") and text(d, "estop") == "closed", 30, "running again")
        browser.find_element("id", "stop").click()
        wait_for(browser, lambda d: tile(d) == ("stopped: nothing moves until RESUME", "bad"), 30, "STOP latched")
        browser.find_element("id", "resume").click()
        wait_for(browser, lambda d: tile(d) == ("running", "good"), 30, "running after RESUME")
    finally:
        live.close()


# --- what a client may hold -------------------------------------------------------------------------------

def server_closed(sock) -> bool:
    """Whether the console has closed this connection (its end read, or a reset); what it sent before is skipped."""
    import socket
    try:
        return sock.recv(65536, socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


def connect(port: int):
    """One TCP connection to the console (blocking, no timeout: server_closed's reads return at once)."""
    import socket
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.settimeout(None)
    return sock


def rss_kb(pid: str = "self") -> int:
    """A process's resident memory."""
    import re
    return int(re.search(r"VmRSS:\s+(\d+)", Path(f"/proc/{pid}/status").read_text()).group(1))


@needs_fwsim
def test_1100_idle_connections_leave_the_host_its_file_handles_its_console_and_its_stop(tmp_path):
    """As a default login's 1024 file handles: 1,100 idle loopback connections are held to the cap (the oldest idle one
    makes room for a new one), the host keeps its handles, a normal request and a STOP from the page still answer, and
    the refusals are said once with a count, never a line (or a traceback) each."""
    import os
    import re
    import resource
    import signal
    with Simulator("native", reset_on_open=False) as sim:
        run, port = run_with_console(tmp_path, sim, "127.0.0.1:0", nofile=1024)
        socks = []
        try:
            page = Console("127.0.0.1", port)
            status, _, body = request(page, "GET", "/")
            csrf = re.search(rb'name="csrf-token" content="([^"]+)"', body).group(1).decode()
            fds = lambda: len(os.listdir(f"/proc/{run.proc.pid}/fd"))  # noqa: E731
            before = fds()
            gone: set[int] = set()
            peak = [before]

            def closed() -> int:
                """How many of the connections the console has closed (and the most handles the host held meanwhile)."""
                peak[0] = max(peak[0], fds())
                gone.update(i for i, s in enumerate(socks) if i not in gone and server_closed(s))
                return len(gone)
            for _ in range(1100):
                socks.append(connect(port))
                if len(socks) % 50 == 0:
                    closed()
            assert wait_until(lambda: closed() >= 1100 - 256, 60), f"the console closed {len(gone)} of 1100"
            assert peak[0] <= before + 256 + 64 and peak[0] < 1024 - 100, (before, peak)
            status, _, body = request(page, "GET", "/api/state")
            assert status == 200 and json.loads(body)["link"]["state"] == "up", "a normal request answers"
            status, _, body = request(page, "POST", "/api/operator/stop", {
                "Content-Type": "application/json", "X-CSRF-Token": csrf, "Origin": f"http://127.0.0.1:{port}"})
            assert status == 200 and json.loads(body)["answer"].startswith("ok: STOP latched"), body
            run.wait_for("console: STOP sent")
            for s in socks:
                s.close()
            socks.clear()
            # Out of file handles all the same (another part of the process took them): accept() fails (EMFILE),
            # asyncio retries each second, and the console says it once, with the count at the end, no traceback.
            assert wait_until(lambda: fds() < before + 8, 30), "the closed connections are gone"
            hard = resource.prlimit(run.proc.pid, resource.RLIMIT_NOFILE)[1]
            resource.prlimit(run.proc.pid, resource.RLIMIT_NOFILE, (fds() + 2, hard))
            socks += [connect(port) for _ in range(20)]
            run.wait_for("console: cannot accept connections")
            from seagr.console.limits import SAY_AGAIN_S  # accept() retried each second meanwhile: counted, said again
            assert wait_until(lambda: "more time(s)" in run.output(), SAY_AGAIN_S + 30), "the count said while it lasts"
            resource.prlimit(run.proc.pid, resource.RLIMIT_NOFILE, (1024, hard))
            assert request(page, "GET", "/api/state")[0] == 200, "the console answers again"
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            out = run.output()
            assert "Traceback" not in out, out[-3000:]
            lines = [ln for ln in out.splitlines() if "idle connection" in ln]
            assert lines and len(lines) <= 3 and "said once" in lines[0], lines[:5]
            failed = [ln for ln in out.splitlines() if "cannot accept" in ln]
            assert 2 <= len(failed) <= 3 and "Too many open files" in failed[0], failed  # at close: what came since
            assert all("more time(s)" in line for line in failed[1:]), failed
            assert len(out.splitlines()) < 40, "no line per connection"
        finally:
            for s in socks:
                s.close()
            run.close()


@needs_fwsim
def test_trickling_heads_slow_or_large_bodies_and_bad_requests_are_bounded_and_said_once(tmp_path):
    """A head trickled a byte every 0.5 s is cut at the head timeout (408); a 200 MB JSON POST with the CSRF token
    gets 413 from its Content-Length, and streamed without one is cut after the limit, memory flat; a body too slow
    gets 408; 50 malformed requests are said once with a count; with every place taken by a live stream a new
    connection is refused, and once one stream ends the console answers again."""
    import selectors
    console = Console("127.0.0.1", 0, max_connections=8, head_timeout_s=2.0)
    console.limits.body_timeout_s = 2.0
    live = Live(tmp_path, console)
    socks = []
    try:
        trickling = [connect(console.port) for _ in range(6)]
        socks += trickling
        started = time.monotonic()
        head = b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 100
        ended: dict[int, float] = {}
        answers: dict[int, bytes] = {i: b"" for i in range(len(trickling))}
        sel = selectors.DefaultSelector()
        for i, s in enumerate(trickling):
            sel.register(s, selectors.EVENT_READ, i)
        sent = 0
        while len(ended) < len(trickling) and time.monotonic() - started < 30:
            for key, _ in sel.select(0.5):
                try:
                    data = key.fileobj.recv(4096)
                except ConnectionResetError:  # closed with the client's next byte unread
                    data = b""
                answers[key.data] += data
                if not data:
                    ended[key.data] = time.monotonic() - started
                    sel.unregister(key.fileobj)
            for i, s in enumerate(trickling):
                if i not in ended and sent < len(head):
                    try:
                        s.send(head[sent:sent + 1])
                    except OSError:
                        pass  # closed already: read on the next turn
            sent += 1
        assert len(ended) == len(trickling), f"{len(ended)} of {len(trickling)} trickling clients dropped in 30 s"
        assert all(a.startswith(b"HTTP/1.1 408") for a in answers.values() if a), answers
        assert any(answers.values()), "the 408 said why"
        assert 1.5 <= min(ended.values()) and max(ended.values()) <= 2.0 + 1.5, ended

        big = {**post_headers(console), "Content-Length": "200000000", "Host": f"127.0.0.1:{console.port}"}
        s = connect(console.port)
        socks.append(s)
        s.sendall(b"POST /api/calibration/gate HTTP/1.1\r\n" + b"".join(f"{k}: {v}\r\n".encode() for k, v in big.items())
                  + b"\r\n")
        answer = s.makefile("rb").read()
        assert answer.startswith(b"HTTP/1.1 413") and b"over 65536 bytes" in answer, answer[:200]

        rss0 = rss_kb()
        s = connect(console.port)
        socks.append(s)
        chunked = {k: v for k, v in big.items() if k != "Content-Length"}
        s.sendall(b"POST /api/calibration/gate HTTP/1.1\r\nTransfer-Encoding: chunked\r\n"
                  + b"".join(f"{k}: {v}\r\n".encode() for k, v in chunked.items()) + b"\r\n")
        mb = b"%x\r\n" % (1 << 20) + b" " * (1 << 20) + b"\r\n"
        streamed = 0
        s.settimeout(10)
        try:
            while streamed < 200 << 20:
                s.sendall(mb)
                streamed += 1 << 20
        except OSError:
            pass  # the console closed the connection: what it refused is not read
        assert streamed < 32 << 20, f"{streamed >> 20} MB taken before the refusal"
        assert rss_kb() - rss0 < 30_000, "memory stays flat"
        assert console.limits.troubles["413"].count == 2

        s = connect(console.port)
        socks.append(s)
        s.sendall(b"POST /api/calibration/gate HTTP/1.1\r\nContent-Length: 10\r\n"
                  + b"".join(f"{k}: {v}\r\n".encode() for k, v in post_headers(console).items() if k != "Content-Length")
                  + f"Host: 127.0.0.1:{console.port}\r\n\r\n{{".encode())
        answer = s.makefile("rb").read()
        assert answer.startswith(b"HTTP/1.1 408") and b"did not arrive within 2 s" in answer, answer[:200]
        status, _, body = request(console, "POST", "/api/calibration/gate", post_headers(console), b'{"d_min_mm": 700}')
        assert status == 200, body
        assert live.board(live.session.link.config_get, P.ConfigKey.D_MIN_MM) == 700, "a body within the limits works"

        for _ in range(50):
            s = connect(console.port)
            s.sendall(b"NOT HTTP AT ALL\r\n\r\n")
            assert s.makefile("rb").read().startswith(b"HTTP/1.1 400")
            s.close()
        said = [n for n in console.state.snapshot()["notices"] if "Invalid HTTP request" in n]
        assert len(said) == 1 and "said once" in said[0], console.state.snapshot()["notices"]
        assert console.limits.troubles["log:Invalid HTTP request received."].count == 50

        streams = []
        for _ in range(8):
            st = connect(console.port)
            st.sendall(f"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1:{console.port}\r\n\r\n".encode())
            streams.append(st)
            socks.append(st)
        for st in streams:
            st.settimeout(10)
            assert st.recv(100).startswith(b"HTTP/1.1 200"), "the stream is open"
        extra = connect(console.port)
        socks.append(extra)
        assert wait_until(lambda: server_closed(extra), 10), "no room: the new connection is closed at once"
        assert console.limits.troubles["cap"].count >= 1
        assert live.flags() is not None and not live.flags() & P.StatusFlag.LATCHED
        streams[0].close()
        assert wait_until(lambda: len(console._server.server_state.connections) < 8, 10)
        status, _, body = request(console, "POST", "/api/operator/stop", post_headers(console))
        assert status == 200 and json.loads(body)["answer"].startswith("ok: STOP latched"), body
        assert live.flags() & P.StatusFlag.LATCHED
    finally:
        for s in socks:
            s.close()
        live.close()
