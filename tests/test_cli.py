"""seagr-host subcommands run as the installed console script: run --check, report, say, sim --session, doctor, calibrate, demo."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from seagr.sim.simulator import Simulator, exists

ROOT = Path(__file__).resolve().parents[1]
HOST = Path(sys.executable).parent / "seagr-host"
needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")
HEADER = "badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"


def host(*args, timeout=120, cwd=ROOT):
    """Run seagr-host (in the repository unless cwd); the completed process (text)."""
    return subprocess.run([str(HOST), *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def video_folder(tmp_path):
    """A folder with one frame of the demo scene as a JPEG."""
    import cv2

    from seagr.sim.scene import demo_scene
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0001.jpg"), demo_scene().render(3000))
    return folder


def test_help_lists_every_subcommand():
    out = host("--help").stdout
    for name in ("run", "demo", "sim", "say", "doctor", "calibrate", "report", "scan", "emotion", "ports", "stop", "resume"):
        assert name in out


def test_run_check_names_file_and_line_of_a_bad_row(tmp_path):
    reg = tmp_path / "attendees.csv"
    reg.write_text(HEADER + "A1,Aiko,Japan,ja,,yes\nA2,Bob,Narnia,en,,no\nA1,Dup,JP,ja,bow,yes\n", encoding="utf-8")
    p = host("run", "--check", "--attendees", reg, "--video", video_folder(tmp_path))
    assert p.returncode != 0
    assert f"{reg}:3: nationality: unknown country 'Narnia'" in p.stdout
    assert f"{reg}:4: badge_id: duplicate 'A1' (first on line 2)" in p.stdout


def test_run_check_passes_good_inputs_and_flags_bad_ones(tmp_path):
    reg = tmp_path / "attendees.json"
    reg.write_text('[{"badge_id": "A1", "nationality": "KR", "preferred_language": "ko", '
                   '"greeting_preference": "", "face_analysis_consent": "yes"}]', encoding="utf-8")
    cultures = tmp_path / "venue.toml"
    cultures.write_text('[[country]]\ncountry = "KR"\nculture = "japan"\n', encoding="utf-8")
    frames = video_folder(tmp_path)
    p = host("run", "--check", "--attendees", reg, "--cultures", cultures, "--video", frames, "--wav", tmp_path / "speech",
             "--log-dir", tmp_path / "logs")
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"the salt {tmp_path / 'logs' / 'seagr.salt'} will be created" in p.stdout
    assert "run --check: ok: 1 attendees (loaded in" in p.stdout and str(cultures) in p.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('[[country]]\ncountry = "KR"\nculture = "klingon"\n', encoding="utf-8")
    p = host("run", "--check", "--cultures", bad, "--video", tmp_path / "missing.mp4", "--port", "/dev/nonexistent-tty")
    assert p.returncode != 0
    assert f"{bad}:1: country[0]: culture: 'klingon'" in p.stdout
    assert "missing.mp4" in p.stdout and "/dev/nonexistent-tty: no such port: is the board plugged in?" in p.stdout
    p = host("run", "--video", frames)
    assert p.returncode == 2 and "--port is required" in p.stderr
    from seagr.speech import audio_problem
    if audio_problem() is not None:  # this machine cannot play: --check says so (a booth laptop with speakers does not)
        p = host("run", "--check", "--video", frames, "--log-dir", tmp_path / "logs")
        assert p.returncode == 1 and audio_problem() in p.stdout


def test_say_writes_a_wav_and_report_reads_a_log(tmp_path):
    wav = tmp_path / "namaste.wav"
    p = host("say", "--culture", "india", "--tone", "softened", "--wav", wav)
    assert p.returncode == 0 and wav.stat().st_size > 10_000 and "voice hi" in p.stdout
    p = host("say", "--culture", "atlantis", "--wav", wav)
    assert p.returncode == 2 and "unknown culture 'atlantis'" in p.stderr
    log = tmp_path / "x.jsonl"
    log.write_text('{"t_ms": 0, "kind": "event", "event": "zone_entered", "gate": "engaged", "distance_mm": 2000}\n'
                   '{"t_ms": 300, "kind": "greet", "sent": true, "greet_ms": 300, "rtt_ms": 2}\n', encoding="utf-8")
    p = host("report", log)
    assert p.returncode == 0 and "zone entered -> GREET, median (ms)  300" in p.stdout
    assert (tmp_path / "x.png").exists()
    p = host("report", tmp_path / "none.jsonl")
    assert p.returncode == 2 and "cannot read" in p.stderr


@needs_fwsim
def test_sim_session():
    p = host("sim", "--session", timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "zone_entered" in p.stdout and "gesture_done" in p.stdout and "fallbacks 0" in p.stdout


@needs_fwsim
def test_doctor_and_calibrate():
    with Simulator("native", trace=True, reset_on_open=False) as sim:
        sim.send("distance 1200")  # someone in front: the sonar hears an echo
        p = host("doctor", "--port", sim.pty, timeout=60)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "handshake ok" in p.stdout and "swept head" in p.stdout
        head_us = [int(line.split()[4]) for line in sim.trace() if line.startswith("T ") and line.split()[2:4] == ["servo", "0"]]
        assert head_us and max(head_us) <= 1560 and min(head_us) >= 1440, "a gentle sweep"
        assert max(head_us) > 1540 and min(head_us) < 1460, "the head servo really moved both ways"
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=600", "--set", "servo_neutral_us:head=1520", "--save")
        assert p.returncode == 0, p.stdout + p.stderr
        assert "d_min_mm                           600" in p.stdout and "saved to EEPROM" in p.stdout
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=9999")
        assert p.returncode == 2 and "the board allows 100..3000 mm" in p.stderr
        p = host("calibrate", "--port", sim.pty, "--set", "servo_neutral_us:nose=1500")
        assert p.returncode == 2 and "unknown servo 'nose'" in p.stderr


@needs_fwsim
def test_demo_short_greets_and_writes_the_timeline(tmp_path):
    p = host("demo", "--short", "--out", "reldemo", timeout=120, cwd=tmp_path)  # relative to the current folder
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"{tmp_path / 'reldemo' / 'scenario.txt'}" in p.stdout
    tmp_path = tmp_path / "reldemo"
    assert "greeting 1: bow for culture japan, saying 'こんにちは' (ja), emotion relaxed, alpha 1.00 beta 1.00" in p.stdout
    assert "zone entered -> GREET sent: median" in p.stdout
    assert (tmp_path / "timeline.png").stat().st_size > 20_000
    assert list((tmp_path / "speech").glob("*.wav"))
    assert "SEAGR-0042" not in (tmp_path / "interaction.jsonl").read_text(encoding="utf-8")


@needs_fwsim
def test_run_greets_from_a_video_against_the_simulator(tmp_path):
    import cv2

    from seagr.records.log import read_log
    from seagr.sim.scene import short_scene
    scene = short_scene()
    scenario, registry = scene.write(tmp_path)
    video = tmp_path / "walk.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (640, 480))
    for i in range(int(scene.end_ms / 1000 * 15)):
        out.write(scene.render(i * 1000 / 15))
    out.release()
    log = tmp_path / "run.jsonl"
    with Simulator("native", scenario=scenario) as sim:
        p = host("run", "--port", sim.pty, "--video", video, "--attendees", registry, "--log", log,
                 "--wav", tmp_path / "speech", "--minutes", 0.13, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "1 visit(s), 1 greeted, 0 fallback(s)" in p.stdout
    records = read_log(log)
    decision = next(r for r in records if r["kind"] == "decision")
    assert decision["culture"] == "japan" and decision["gesture"] == "bow"
    assert next(r for r in records if r["kind"] == "badge")["registered"]
    assert any(r["kind"] == "speech" and r["spoken"] for r in records)


@needs_fwsim
def test_sim_prints_its_pty_and_takes_control_commands():
    p = subprocess.run([str(HOST), "sim", "--speed", "0"], input="distance 1500\nbogus 1\nquit\n",
                       capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    first = p.stdout.splitlines()[0]
    assert first.startswith("PTY /dev/") and "connect with: seagr-host run --port" in p.stdout


def test_an_unknown_option_gets_did_you_mean_with_the_subcommands_usage():
    p = host("run", "--prot", "/dev/ttyACM0")
    assert p.returncode == 2
    assert p.stderr.startswith("usage: seagr-host run ") and "--port PORT" in p.stderr
    assert "seagr-host run: error: unrecognized arguments: --prot /dev/ttyACM0 (--prot: did you mean --port?)" in p.stderr
    p = host("calibrate", "--port", "x", "--svae")
    assert p.returncode == 2 and "usage: seagr-host calibrate" in p.stderr and "did you mean --save?" in p.stderr
    p = host("docter", "--port", "x")
    assert p.returncode == 2 and "unknown command 'docter': did you mean doctor?" in p.stderr


@needs_fwsim
def test_sim_scenario_is_relative_to_the_current_folder(tmp_path):
    from seagr.board.blocking import BlockingLink as Link
    (tmp_path / "booth_scene.txt").write_text("0 distance 1500\n300 quit\n", encoding="utf-8")
    p = host("sim", "--scenario", "missing.txt", cwd=tmp_path)
    assert p.returncode == 2 and f"missing.txt: no such file (looked for {tmp_path / 'missing.txt'})" in p.stderr
    proc = subprocess.Popen([str(HOST), "sim", "--scenario", "booth_scene.txt"], cwd=tmp_path, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        assert first.startswith("PTY /dev/"), first + proc.stderr.read()
        link = Link(first.split()[1], reconnect=False)
        link.open()  # the open starts the board and its scenario, which quits at 300 ms
        assert proc.wait(20) == 0
        link.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)


def test_a_build_older_than_its_sources_is_said(tmp_path):
    import os

    from seagr.paths import stale_note
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.c").write_text("int a;\n")
    built = tmp_path / "prog"
    built.write_text("")
    os.utime(src / "a.c", (1000, 1000))
    assert stale_note(built, [src]) is None
    (src / "b.c").write_text("int b;\n")
    os.utime(built, (2000, 2000))
    note = stale_note(built, [src])
    assert note is not None and f"{built} is older than {src / 'b.c'}" in note and "make sim" in note


def test_listen_refuses_what_it_cannot_use_in_one_line(tmp_path):
    """listen's input checks, before any model loads (so these run without engineer asr's recogniser)."""
    p = host("listen")
    assert p.returncode == 2 and "seagr-host listen: give WAV files or --mic N|default" in p.stderr
    (tmp_path / "notes.txt").write_text("not audio")
    p = host("listen", tmp_path / "notes.txt")
    assert p.returncode == 1 and f"seagr-host listen: {tmp_path / 'notes.txt'}: not a WAV file" in p.stderr
    assert "Traceback" not in p.stderr
    p = host("listen", "--seconds", "3", tmp_path / "notes.txt")
    assert p.returncode == 2 and "--seconds goes with --mic" in p.stderr


def test_listen_prints_one_line_per_reply_in_real_espeak_wavs(tmp_path):
    """End to end with the real recogniser (Whisper base, installed by make setup) and replies.match_speech."""
    import json
    import shutil
    import wave

    import numpy as np
    if shutil.which("espeak-ng") is None:
        pytest.skip("espeak-ng is not installed")
    ja = tmp_path / "ja.wav"
    # word breaks as the demo's reply: espeak-ng's ja voice says ち clearly only between them (Whisper hears こんにきは)
    subprocess.run(["espeak-ng", "-v", "ja", "-w", str(ja), "こん にち は"], check=True)
    with wave.open(str(ja)) as w:
        mono = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
        rate = w.getframerate()
    stereo = tmp_path / "stereo.wav"
    with wave.open(str(stereo), "wb") as w:  # the same reply as two channels at its rate (22050 Hz)
        w.setnchannels(2)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.repeat(mono, 2).tobytes())
    quiet = tmp_path / "quiet.wav"
    with wave.open(str(quiet), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(bytes(2 * 16000))
    p = host("listen", ja, stereo, quiet, timeout=180)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(line) for line in p.stdout.splitlines()]
    assert [line["file"] for line in lines] == [str(ja), str(stereo)], p.stdout
    for line in lines:
        assert line["language"] == "ja" and line["culture"] == "japan" and line["phrase_id"].startswith("ja/")
        assert 0 < line["confidence"] <= 1 and line["speech_ms"] > 300 and line["recognise_ms"] > 0
        assert "text" not in line  # never the transcript
    assert f"{stereo}: 2 channels mixed to mono, resampled from 22050 Hz to 16000 Hz" in p.stderr
    assert f"{quiet}: silent: the audio peaks at -inf dBFS" in p.stderr and f"{quiet}: no speech in 1.0 s" in p.stderr


def test_listen_without_a_microphone_says_so_in_one_line():
    """listen --mic on a machine without an input device (this one): one line, exit 2. Needs engineer asr's recogniser
    (the listener makes it before it opens the microphone): runs after the merge."""
    sd = pytest.importorskip("sounddevice")
    pytest.importorskip("seagr.listening.recogniser")
    if any(d["max_input_channels"] > 0 for d in sd.query_devices()):
        pytest.skip("this machine has an input device")
    p = host("listen", "--mic", "default", "--seconds", "2", timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == ["seagr-host listen: microphone default: PortAudio finds no input device "
                                             "(is a microphone plugged in? seagr-host doctor lists them)"]
