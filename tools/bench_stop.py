"""make bench: STOP from every source (key, the control socket of seagr-host stop, the console, the venue) to the board, on a real seagr-host run against seagr-fwsim with a broker (DESIGN: <= 50 ms)."""
from __future__ import annotations

import http.client
import json
import os
import re
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))
sys.path.insert(0, str(ROOT / "tests"))

import mosquitto  # noqa: E402
from hostproc import Host  # noqa: E402

from seagr.records.log import read_log  # noqa: E402
from seagr.session import control  # noqa: E402
from seagr.sim.simulator import Simulator, exists  # noqa: E402
from seagr.venue.wire import PAYLOAD_VERSION, make_client  # noqa: E402
from seagr.venue.options import config_from_args  # noqa: E402

ROUNDS = 20  # STOPs per source
TARGET_MS = 50.0
SETTLE_S = 0.3  # between a RESUME and the next STOP (heartbeats and STATUS polls go on meanwhile, as in a day)


def board_events(log: Path, event: str, after_mono_ms: float) -> list[float]:
    """The host's monotonic ms of each board EVENT of this kind in the run's log after a moment."""
    out = []
    for rec in read_log(log) if log.exists() else []:
        if rec.get("kind") == "event" and rec.get("event") == event and rec.get("mono_ms", 0) > after_mono_ms:
            out.append(float(rec["mono_ms"]))
    return out


def wait_event(log: Path, event: str, after_mono_ms: float, timeout_s: float = 10.0) -> float:
    """The first such EVENT after the moment (the log is written by the run as it goes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = board_events(log, event, after_mono_ms)
        if got:
            return got[0]
        time.sleep(0.01)
    raise SystemExit(f"bench-stop: no {event} from the board within {timeout_s:.0f} s")


def main() -> int:
    """Run the session, send STOP ROUNDS times from each source, print median and worst per source."""
    if not exists("native"):
        print("bench-stop: build/native/seagr-fwsim is not built (make sim); skipped")
        return 0
    with tempfile.TemporaryDirectory(prefix="seagr-stop-") as tmp_name:
        tmp = Path(tmp_name)
        os.environ["XDG_RUNTIME_DIR"] = str(tmp)  # this bench's own control-socket folder
        broker = mosquitto.Broker(tmp / "broker")
        frames = tmp / "frames"
        frames.mkdir()
        import cv2

        from seagr.sim.scene import background
        cv2.imwrite(str(frames / "f0001.jpg"), background())
        log = tmp / "run.jsonl"
        venue = ["--mqtt", broker.url, "--mqtt-user", mosquitto.USER, "--mqtt-password-file", str(broker.password_file),
                 "--venue", "hall-1"]
        try:
            with Simulator("native") as sim:
                run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", log, "--console",
                           "127.0.0.1:0", *venue, "--robot-id", "desk", "--venue-salt", tmp / "venue.salt", tty=True)
                try:
                    run.wait_for("run: link up")
                    run.wait_for("robot desk of venue hall-1 on mqtt://")
                    port = int(re.search(r"console on http://127\.0\.0\.1:(\d+)/", run.output()).group(1))
                    results = measure(run, sim.pty, port, log, venue)
                    run.key("q")
                    run.finish()
                finally:
                    run.close()
        finally:
            broker.close()
    worst = 0.0
    for source, ms in results.items():
        worst = max(worst, max(ms))
        print(f"bench-stop: {source:<33} STOP -> board -> its EVENT back: median {statistics.median(ms):5.1f} ms, "
              f"worst {max(ms):5.1f} ms over {len(ms)} (target {TARGET_MS:.0f} ms)")
    print(f"bench-stop: worst of all sources {worst:.1f} ms: {'within' if worst <= TARGET_MS else 'OVER'} the "
          f"{TARGET_MS:.0f} ms target (an upper bound: the board's 'stopped' EVENT has to come back to be seen)")
    return 0


def measure(run: Host, pty: str, console_port: int, log: Path, venue: list[str]) -> dict[str, list[float]]:
    """STOP ROUNDS times from each source; each followed by a RESUME through the control socket."""
    sock = control.socket_path(pty)
    page = http.client.HTTPConnection("127.0.0.1", console_port, timeout=10)
    page.request("GET", "/", headers={"Host": f"127.0.0.1:{console_port}"})
    csrf = re.search(rb'name="csrf-token" content="([^"]+)"', page.getresponse().read()).group(1).decode()
    headers = {"Host": f"127.0.0.1:{console_port}", "Content-Type": "application/json", "X-CSRF-Token": csrf,
               "Origin": f"http://127.0.0.1:{console_port}"}
    args = dict(zip(("mqtt", "mqtt_user", "mqtt_password_file", "venue"), venue[1::2]))
    from types import SimpleNamespace
    cfg = config_from_args(SimpleNamespace(mqtt_ca=None, robot_id=None, venue_salt=None, venue_queue=None, **args))

    def key() -> None:
        """The s key on the run's terminal."""
        run.key("s")

    def socket() -> None:
        """What seagr-host stop does once it runs: one line on the session's control socket."""
        control._ask(sock, "stop")

    def console() -> None:
        """The console's STOP button: its POST."""
        page.request("POST", "/api/operator/stop", body=b"{}", headers=headers)
        page.getresponse().read()

    publisher = make_client(cfg, "seagr-bench-stop")
    publisher.connect(cfg.host, cfg.port)
    publisher.loop_start()

    def venue_stop() -> None:
        """What seagr-host stop --venue publishes (from a client already connected): the retained command."""
        body = {"v": PAYLOAD_VERSION, "command": "stop", "id": uuid.uuid4().hex, "by": "bench", "wall": ""}
        publisher.publish(f"{cfg.base}/cmd", json.dumps(body), qos=1, retain=True)

    sources = {"key on the terminal": key, "control socket (seagr-host stop)": socket, "console button": console,
               "venue (MQTT)": venue_stop}
    results: dict[str, list[float]] = {name: [] for name in sources}
    for _ in range(ROUNDS):
        for name, send in sources.items():
            t0_ms = time.monotonic() * 1000.0
            send()
            results[name].append(wait_event(log, "stopped", t0_ms) - t0_ms)
            t1_ms = time.monotonic() * 1000.0
            control._ask(sock, "resume")
            wait_event(log, "resumed", t1_ms)
            time.sleep(SETTLE_S)
    page.close()
    publisher.loop_stop()
    publisher.disconnect()
    return results


if __name__ == "__main__":
    sys.exit(main())
