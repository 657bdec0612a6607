"""The thread budget of a full run (DESIGN: at most 8 long-lived in run --console --mqtt; only the session's loop touches the link): a real run with camera, speech, console preview and venue bridge, asked through its control socket."""
from __future__ import annotations

import http.client
import re
import signal

import mosquitto
import pytest
from hostproc import Host

from seagr.session import control
from seagr.sim.simulator import Simulator, exists

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")
MAX_THREADS = 8  # DESIGN section 5; docs/ARCHITECTURE.md says what each one is for
CAMERA_IMAGES = 300
EXPECTED = {"MainThread", "seagr-camera", "seagr-tracker", "seagr-sub-log", "seagr-sub-terminal", "seagr-speech",
            "seagr-venue", "seagr-console-preview"}


@needs_fwsim
def test_run_with_console_and_mqtt_holds_at_most_eight_threads(tmp_path, frames, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))  # this test's own control-socket folder
    still = (frames / "f0001.jpg").read_bytes()
    for i in range(2, CAMERA_IMAGES + 1):  # a camera that runs for the whole test: CAMERA_IMAGES at 5 fps
        (frames / f"f{i:04d}.jpg").write_bytes(still)
    broker = mosquitto.Broker(tmp_path / "broker")
    scenario = tmp_path / "walk.txt"
    scenario.write_text("0 distance 3900\n300 walk 1400 600\n", encoding="utf-8")  # a visitor: greeting and speech
    try:
        with Simulator("native", scenario=scenario) as sim:
            run = Host("run", "--port", sim.pty, "--video", frames, "--video-fps", "5", "--wav", tmp_path / "wav", "--log-dir",
                       tmp_path / "logs", "--console", "127.0.0.1:0", "--mqtt", broker.url, "--mqtt-user", mosquitto.USER,
                       "--mqtt-password-file", broker.password_file, "--venue", "hall-1",
                       "--robot-id", "desk", "--venue-salt", tmp_path / "venue.salt")
            try:
                run.wait_for("run: link up")
                port = int(re.search(r"console on http://127\.0\.0\.1:(\d+)/", run.output()).group(1))
                run.wait_for("robot desk of venue hall-1 on mqtt://")
                run.wait_for(" said ")  # the speech worker has spoken the greeting
                viewer = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
                viewer.request("GET", "/preview.mjpg", headers={"Host": f"127.0.0.1:{port}"})
                response = viewer.getresponse()
                assert response.status == 200 and response.read(2) == b"--", "a browser watches the preview"
                answer = control.ask_session(sim.pty, "threads")[1]
                viewer.close()
                count, names = re.fullmatch(r"ok: (\d+) thread\(s\): (.*)", answer).groups()
                threads = set(names.split(", "))
                assert int(count) <= MAX_THREADS, answer
                assert threads <= EXPECTED, f"a thread docs/ARCHITECTURE.md does not list: {threads - EXPECTED}"
                assert {"MainThread", "seagr-camera", "seagr-tracker", "seagr-speech", "seagr-venue",
                        "seagr-console-preview"} <= threads, answer
                run.proc.send_signal(signal.SIGINT)
                assert run.finish() == 0, run.output()
            finally:
                run.close()
    finally:
        broker.close()
