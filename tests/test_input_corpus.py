"""No traceback for any input: every file or argument a person gives (registry, cultures TOML/JSON, log, salt, report input, paths) through the real command line ends in file:line: problem (or the argument's name) and exit 1 or 2."""
from __future__ import annotations

import json
import time

import pytest

from seagr.cli import main
from seagr.greeting.registry import Registry

HEADER = "badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"


def run_cli(capsys, *argv) -> tuple[int, str]:
    """seagr-host in this process (an exception would fail the test): (exit status, stdout + stderr)."""
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out + out.err


def check(capsys, tmp_path, *extra) -> tuple[int, str]:
    """run --check with a valid log folder, WAV speech and a folder of one frame (only what the case gives is wrong)."""
    import cv2
    import numpy as np
    frames = tmp_path / "frames"
    frames.mkdir(exist_ok=True)
    cv2.imwrite(str(frames / "f.jpg"), np.zeros((48, 64, 3), np.uint8))
    return run_cli(capsys, "run", "--check", "--log-dir", tmp_path / "logs", "--wav", tmp_path / "speech",
                   "--video", frames, *extra)


def write(tmp_path, name, data) -> object:
    """A file with this text (str, UTF-8) or these bytes."""
    p = tmp_path / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data, encoding="utf-8")
    return p


# (case, file name, content, option, what the output must say; {p} is the file's path)
REGISTRY_CASES = [
    ("csv field over 1,000,000 characters", "big-field.csv", HEADER + 'A1,"' + "x" * 1_100_000 + '",JP,ja,,yes\n',
     "{p}:2: row: field larger than field limit"),
    ("csv field over 131,072 characters loads", "long-name.csv", HEADER + "A1," + "x" * 200_000 + ",JP,ja,,yes\nA2,y,Narnia,,,\n",
     "{p}:3: nationality: unknown country 'Narnia'"),
    ("5,000-digit JSON integer", "digits.json", '[{"badge_id": "A1", "nationality": ' + "9" * 5000 + "}]",
     "{p}:1: JSON: Exceeds the limit"),
    ("JSON nested 100,000 deep", "deep.json", "[" * 100_000 + "]" * 100_000, "{p}:1: JSON: nested too deep"),
    ("NUL bytes in a CSV", "nul.csv", HEADER + "A\x001,Aiko,Japan,ja,,yes\nA2,Bo\x00b,JP,ja,,yes\n",
     "{p}:2: badge_id: 'A\\x001' can never be read from a badge"),
    ("ids the badge reader can never return", "ids.csv",
     HEADER + "2024#0042,a,JP,,,\nID+7,b,JP,,,\n_x1,c,JP,,,\nname@corp,d,JP,,,\nOK-1,e,JP,,,\n",
     "{p}:5: badge_id: 'name@corp' can never be read from a badge"),
    ("Latin-1 registry", "latin1.csv", (HEADER + "A1,Jos\xe9,Espa\xf1a,es,,yes\n").encode("latin-1"),
     "{p}:2: not UTF-8 text (invalid continuation byte at byte"),
    ("a directory as the registry", "folder.csv", None, "{p}: is a directory, not a registry file"),
    ("a PNG as the registry", "image.json", b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8, "{p}:1: not UTF-8 text"),
    ("an ambiguous country", "korea.csv", HEADER + "A1,a,Korea,,,\n", "{p}:2: nationality: ambiguous country 'Korea': "
     "one of Korea, Democratic People's Republic of (KP); Korea, Republic of (KR)"),
]


@pytest.mark.parametrize("case,name,content,expect", REGISTRY_CASES, ids=[c[0] for c in REGISTRY_CASES])
def test_registry_inputs_end_in_file_line_problem(capsys, tmp_path, case, name, content, expect):
    if content is None:
        p = tmp_path / name
        p.mkdir()
    else:
        p = write(tmp_path, name, content)
    rc, out = check(capsys, tmp_path, "--attendees", p)
    assert rc == 1 and expect.format(p=p) in out, out[-2000:]
    assert "Traceback" not in out


def test_latin1_registry_message_suggests_encoding_and_encoding_reads_it(capsys, tmp_path):
    p = write(tmp_path, "latin1.csv", (HEADER + "A1,Jos\xe9,Espa\xf1a,es,,yes\n").encode("latin-1"))
    rc, out = check(capsys, tmp_path, "--attendees", p)
    assert rc == 1 and "--encoding" in out
    reg = Registry.load(p, encoding="latin-1")
    assert reg.lookup("A1").nationality == "ES" and reg.lookup("A1").name == "José"
    rc, out = check(capsys, tmp_path, "--attendees", p, "--encoding", "klingon-8")
    assert rc == 1 and "--encoding 'klingon-8': unknown encoding" in out


CATALOGUE_CASES = [
    ("Latin-1 TOML", "latin1.toml", '[[culture]]\nkey = "france"\nphrase = "Bonjour \xe0 tous"\n'.encode("latin-1"),
     "{p}:3: not UTF-8 text"),
    ("TOML nested 5,000 deep", "deep.toml", "x = " + "[" * 5000 + "]" * 5000 + "\n", "{p}:1: nested too deep"),
    ("JSON nested 100,000 deep", "deep.json", "[" * 100_000 + "]" * 100_000, "{p}:1: nested too deep"),
    ("5,000-digit JSON integer", "digits.json", '{"culture": [{"id": ' + "9" * 5000 + "}]}", "{p}:1: Exceeds the limit"),
    ("a NUL escape in a phrase", "nul.toml", '[[culture]]\nkey = "france"\nphrase = "Bon\\u0000jour"\n',
     "{p}:1: culture[0]: phrase: control character '\\x00' at position 4"),
    ("a raw NUL byte in TOML", "rawnul.toml", b'[[culture]]\nkey = "france"\nphrase = "Bon\x00jour"\n', "{p}:3: "),
    ("a control character in phrases", "ctl.toml", '\n[[culture]]\nkey = "japan"\nphrases = { en = "Hi\\u001b[2J" }\n',
     "{p}:2: culture[0]: phrases.en: control character '\\x1b'"),
    ("a broken TOML line", "broken.toml", '[[country]]\ncountry = "UK\nculture = "japan"\n', "{p}:2: "),
    ("a directory as the catalogue", "folder.toml", None, "{p}: is a directory, not a catalogue file"),
]


@pytest.mark.parametrize("case,name,content,expect", CATALOGUE_CASES, ids=[c[0] for c in CATALOGUE_CASES])
def test_catalogue_inputs_end_in_file_line_problem(capsys, tmp_path, case, name, content, expect):
    if content is None:
        p = tmp_path / name
        p.mkdir()
    else:
        p = write(tmp_path, name, content)
    rc, out = check(capsys, tmp_path, "--cultures", p)
    assert rc == 1 and expect.format(p=p) in out, out[-2000:]


def test_a_utf8_bom_toml_loads(capsys, tmp_path):
    p = write(tmp_path, "bom.toml", "\ufeff[[country]]\ncountry = \"UK\"\nculture = \"japan\"\n")
    rc, out = check(capsys, tmp_path, "--cultures", p)
    assert str(p) in out and "Invalid statement" not in out and "culture" not in out.split(str(p))[-1][:40]


PATH_CASES = [
    ("--log under a file", lambda t: ["--log", write(t, "afile", "x") / "x.jsonl"], "is not a directory"),
    ("--log in /proc", lambda t: ["--log", "/proc/seagr.jsonl"], "--log /proc/seagr.jsonl: "),
    ("--log-dir is a file", lambda t: ["--log-dir", write(t, "afile", "x")], "is not a directory"),
    ("a directory as --log-salt", lambda t: ["--log-salt", t], "the salt must be a regular file, not a directory"),
    ("a readable salt", lambda t: ["--log-salt", _readable_salt(t)], "may be read by others (mode 0644)"),
    ("a bad venue language", lambda t: ["--venue-language", "english!"], "--venue-language 'english!': not a language code"),
    ("no frames per second", lambda t: ["--video-fps", "0"], "--video-fps 0.0: must be above 0"),
    ("negative minutes", lambda t: ["--minutes", "-1"], "--minutes -1.0: must be above 0"),
    ("a deadline past the board's", lambda t: ["--greet-deadline-ms", "5000"], "--greet-deadline-ms 5000: must be between 150 and 1100 ms"),
    ("bad --columns", lambda t: ["--columns", "badge=Barcode"], "--columns: unknown field 'badge'"),
    ("unknown preset", lambda t: ["--attendees", write(t, "a.csv", HEADER), "--preset", "cvent9"], "--preset 'cvent9': one of"),
    ("--wav is a file", lambda t: ["--wav", write(t, "afile", "x")], "--wav "),
]


def _readable_salt(tmp_path):
    """A salt file others may read."""
    p = write(tmp_path, "salt", "0123456789abcdef0123")
    p.chmod(0o644)
    return p


@pytest.mark.parametrize("case,args,expect", PATH_CASES, ids=[c[0] for c in PATH_CASES])
def test_paths_and_numbers_are_checked_by_run_check(capsys, tmp_path, case, args, expect):
    rc, out = check(capsys, tmp_path, *args(tmp_path))
    assert rc == 1 and expect in out, out[-2000:]


REPORT_CASES = [
    ("a PNG", "image.png", b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8, 2, "no log records ("),
    ('"t_ms": "abc"', "abc.jsonl", '{"t_ms": "abc", "kind": "event"}\n{"t_ms": 5, "kind": "event", "event": "zone_entered"}\n',
     0, "{p}:1: t_ms 'abc' is not a number"),
    ("a 5,000-digit integer", "digits.jsonl", '{"t_ms": ' + "9" * 5000 + ', "kind": "x"}\n{"t_ms": 1, "kind": "link"}\n',
     0, "{p}:1: not a log record"),
    ("nested 100,000 deep", "deep.jsonl", "[" * 100_000 + "]" * 100_000 + '\n{"t_ms": 1, "kind": "link"}\n', 0,
     "{p}:1: not a log record"),
    ("NUL bytes", "nul.jsonl", b'{"t_ms": 1, "kind": "link"}\n\x00\x00\x00\n{"t_ms": 2, "kind": "link"}\n', 0,
     "{p}:2: not JSON"),
    ("a directory", "folder.jsonl", None, 2, "{p}: is a directory, not a log"),
    ("an empty file", "empty.jsonl", "", 2, "{p}: no log records"),
]


@pytest.mark.parametrize("case,name,content,rc_expected,expect", REPORT_CASES, ids=[c[0] for c in REPORT_CASES])
def test_report_inputs_are_skipped_or_refused_without_traceback(capsys, tmp_path, case, name, content, rc_expected, expect):
    if content is None:
        p = tmp_path / name
        p.mkdir()
    else:
        p = write(tmp_path, name, content)
    rc, out = run_cli(capsys, "report", p, "--no-png")
    assert rc == rc_expected and expect.format(p=p) in out, out[-2000:]


def test_report_json_is_one_valid_document(capsys, tmp_path):
    p = write(tmp_path, "s.jsonl", '{"t_ms": 0, "wall": "2026-12-15T10:00:00.000+01:00", "kind": "event", "event": "zone_entered"}\n'
              "garbage\n" '{"t_ms": 300, "wall": "2026-12-15T10:00:00.300+01:00", "kind": "greet", "sent": true, "greet_ms": 300}\n')
    rc, out = run_cli(capsys, "report", p, "--json", "--png", tmp_path / "t.png")
    doc = json.loads(out)
    assert rc == 0 and doc["summary"]["visits"] == 1 and doc["bad_lines"] == 1
    assert doc["summary"]["visits_per_hour"] == {"2026-12-15 10": 1} and doc["timeline"] == str(tmp_path / "t.png")
    rc, out = run_cli(capsys, "report", p, "--from", "25:00")
    assert rc == 2 and "--from '25:00': expected a clock time HH:MM" in out


def test_a_semicolon_export_with_short_country_forms_loads(tmp_path):
    p = write(tmp_path, "excel.csv", "\ufeffbadge_id;name;nationality;preferred_language;greeting_preference;"
              "face_analysis_consent\r\nA1;Ann;UK;en;;yes\r\nA2;Ivan;Russia;ru;;no\r\nA3;Min;South Korea;ko;;\r\n"
              "A4;Sam;USA;;;\r\n")
    reg = Registry.load(p)
    assert [reg.lookup(b).nationality for b in ("A1", "A2", "A3", "A4")] == ["GB", "RU", "KR", "US"]
    tab = write(tmp_path, "tab.csv", "badge_id\tnationality\nT1\tUAE\n")
    assert Registry.load(tab).lookup("T1").nationality == "AE"


def test_an_eventbrite_export_maps_its_columns(tmp_path):
    p = write(tmp_path, "eventbrite.csv", "Order #,Order Date,First Name,Last Name,Email,Quantity,Ticket Type,Attendee #,"
              "Barcode #,Home Country,Attendee Status\n"
              "1001,2026-11-01,Aiko,Tanaka,a@example.org,1,General,2001,0814847311126137001,Japan,Attending\n"
              "1002,2026-11-02,Raj,Patel,r@example.org,1,General,2002,0814847311126137002,India,Attending\n")
    reg = Registry.load(p)
    assert reg.lookup("0814847311126137001").nationality == "JP" and reg.lookup("0814847311126137002").nationality == "IN"
    assert ("columns read (eventbrite preset, found from the header): badge_id <- 'Barcode #', nationality <- "
            "'Home Country', name <- 'First Name'") in reg.notes
    custom = write(tmp_path, "custom.csv", "Ticket,Land\nT-1,Deutschland\n")
    reg = Registry.load(custom, columns={"badge_id": "Ticket", "nationality": "Land"})
    assert reg.lookup("T-1").nationality == "DE"


def test_run_starts_with_the_good_rows_and_strict_refuses(tmp_path):
    from seagr.session.inputs import load_inputs
    from seagr.session.settings import Settings
    p = write(tmp_path, "mixed.csv", HEADER + "A1,a,JP,,,yes\nA2,b,Narnia,,,\nA3,c,FR,,,no\n")
    inputs = load_inputs(str(p), [], Settings(), strict=False)
    assert not inputs.problems and len(inputs.registry) == 2 and inputs.bad_rows == 1
    assert inputs.skipped == [f"{p}:3: nationality: unknown country 'Narnia' (a country name, ISO 3166 alpha-2 or alpha-3)"]
    strict = load_inputs(str(p), [], Settings(), strict=True)
    assert strict.registry is None and strict.problems == inputs.skipped


def test_a_million_row_registry_loads(tmp_path):
    nations = ["Japan", "JP", "USA", "DEU", "France", "UK", "IN", "BRA", "Thailand", "NG", "AE", "Russia"]
    p = tmp_path / "million.csv"
    with open(p, "w", encoding="utf-8") as f:
        f.write(HEADER)
        for i in range(1_000_000):
            f.write(f"M{i:07d},Person {i},{nations[i % 12]},{['en', 'ja', ''][i % 3]},{['', 'none', 'bow'][i % 3]},"
                    f"{['yes', 'no'][i % 2]}\n")
    t0 = time.perf_counter()
    reg = Registry.load(p)  # its time is measured by make bench (tools/bench_day.py)
    assert len(reg) == 1_000_000, f"loaded in {time.perf_counter() - t0:.1f} s"
    assert reg.lookup("M0999999").nationality == "DE" and reg.lookup("M0000011").nationality == "RU" and reg.lookup("M0000005").nationality == "GB"


def test_every_option_a_message_suggests_exists():
    """Messages say what to do (--no-voice, --wav DIR, --encoding ...): each option they name is a real option."""
    import re
    from pathlib import Path

    from seagr.cli import build_parser
    parser = build_parser()
    options = {"--version", "--help"}
    for sub in parser._subparsers._group_actions[0].choices.values():
        for action in sub._actions:
            options.update(o for o in action.option_strings if o.startswith("--"))
    other_programs = {"--stdin", "--no-deps", "--require-hashes", "--hash", "--disable-pip-version-check",
                      "--force-reinstall", "--no-reset-on-open"}  # espeak-ng's, pip's, the simulators' own
    src = Path(__file__).resolve().parents[1] / "host" / "seagr"
    missing = {}
    for f in src.rglob("*.py"):
        for m in re.finditer(r"--[a-z][a-z0-9-]+", f.read_text(encoding="utf-8")):
            if m.group(0) not in options | other_programs:
                missing.setdefault(m.group(0), f.name)
    assert not missing, missing


def _fifo(tmp_path, name):
    """A FIFO nobody writes to (reading it would wait for good)."""
    import os
    p = tmp_path / name
    os.mkfifo(p)
    return p


# (case, argv given the tmp folder, exit status, what the one stderr line says; {t} is the tmp folder)
SPECIAL_CASES = [
    ("report of a FIFO", lambda t: ["report", _fifo(t, "log.jsonl")], 2, "{t}/log.jsonl: is a FIFO, not a regular file"),
    ("calibrate --from a FIFO", lambda t: ["calibrate", "--port", "/dev/null", "--from", _fifo(t, "b.json")], 2,
     "{t}/b.json: is a FIFO, not a regular file"),
    ("calibrate --from a Latin-1 file", lambda t: ["calibrate", "--port", "/dev/null", "--from",
                                                   write(t, "l1.json", '{\n"d_min_mm": 600, "x": "\xe9"}'.encode("latin-1"))],
     2, "{t}/l1.json:2: not UTF-8 text (invalid continuation byte at byte 25)"),
    ("calibrate --to a folder", lambda t: ["calibrate", "--port", "/dev/null", "--to", t], 2,
     "--to {t}: is a directory; give a file name"),
    ("sim --scenario a FIFO", lambda t: ["sim", "--scenario", _fifo(t, "s.txt")], 2, "{t}/s.txt: is a FIFO, not a regular file"),
    ("scan a 30,000 x 30,000 PNG", lambda t: ["scan", _huge_png(t, 30_000, 30_000)], 1,
     "{t}/30000x30000.png: more than 179 Mpx; images are read up to 50 Mpx"),
    ("emotion on a 30,000 x 30,000 PNG", lambda t: ["emotion", _huge_png(t, 30_000, 30_000)], 1,
     "{t}/30000x30000.png: more than 179 Mpx; images are read up to 50 Mpx"),
    ("scan a 9,000 x 9,000 PNG", lambda t: ["scan", _huge_png(t, 9_000, 9_000)], 1,
     "{t}/9000x9000.png: 9000x9000 px is 81 Mpx; images are read up to 50 Mpx"),
    ("scan a 10,000 x 6,000 Radiance HDR (a header Pillow cannot read)", lambda t: ["scan", _huge_hdr(t, 10_000, 6_000)], 1,
     "{t}/10000x6000.hdr: larger than OpenCV is let decode; images are read up to 50 Mpx"),
    ("scan a 200,000 x 1 PNG", lambda t: ["scan", _huge_png(t, 200_000, 1)], 1,
     "{t}/200000x1.png: 200000x1 px: a side over 20000 px is not a photo"),
    ("emotion on a 200,000 x 1 PNG", lambda t: ["emotion", _huge_png(t, 200_000, 1)], 1,
     "{t}/200000x1.png: 200000x1 px: a side over 20000 px is not a photo"),
]


def _huge_png(tmp_path, w: int, h: int):
    """A valid PNG of w x h black pixels, a few KB on disk (one zlib stream of zero rows)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    z = zlib.compressobj(9)
    row = b"\x00" * (1 + 3 * w)
    data = b"".join(z.compress(row) for _ in range(min(h, 64))) + z.flush()  # enough rows for the header to be read
    p = tmp_path / f"{w}x{h}.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                  + chunk(b"IDAT", data) + chunk(b"IEND", b""))
    return p


def _huge_hdr(tmp_path, w: int, h: int):
    """A valid Radiance HDR of w x h black pixels (run-length encoded scanlines: about 600 bytes each)."""
    runs = [min(127, w - i) for i in range(0, w, 127)]
    line = bytes([2, 2, w >> 8, w & 0xFF]) + b"".join(bytes([128 + n, 0]) for n in runs) * 4
    p = tmp_path / f"{w}x{h}.hdr"
    p.write_bytes(f"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n".encode() + line * h)
    return p


# seagr-host's main, then the peak resident memory of its own address space (VmHWM; a fork's ru_maxrss would count
# the parent's pages too) written to the file named by argv[1].
PEAK_WRAPPER = ("import re, sys\nfrom seagr.cli import main\nrc = main(sys.argv[2:])\n"
                "open(sys.argv[1], 'w').write(re.search(r'VmHWM:\\s*(\\d+)', open('/proc/self/status').read()).group(1))\n"
                "sys.exit(rc)\n")


@pytest.mark.parametrize("case,argv,rc_expected,expect", SPECIAL_CASES, ids=[c[0] for c in SPECIAL_CASES])
def test_special_files_huge_images_and_unwritable_targets_end_in_one_line(tmp_path, case, argv, rc_expected, expect):
    import subprocess
    import sys
    peak = tmp_path / "peak-kb"
    p = subprocess.run([sys.executable, "-c", PEAK_WRAPPER, str(peak), *map(str, argv(tmp_path))], capture_output=True,
                       text=True, timeout=60, stdin=subprocess.DEVNULL)
    lines = [x for x in p.stderr.strip().splitlines() if not x.startswith(("usage:", " "))]  # argparse's usage first
    assert p.returncode == rc_expected and len(lines) == 1 and expect.format(t=tmp_path) in lines[0], (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr and p.stdout == ""
    if peak.exists():  # argparse's refusals exit before
        assert int(peak.read_text()) < 600 * 1024, f"{case}: peak {int(peak.read_text()) / 1024:.0f} MB"


@pytest.mark.parametrize("where", ["file", "folder"])
def test_run_check_refuses_a_huge_video_image_in_one_line_with_memory_bounded(tmp_path, where):
    import subprocess
    import sys
    folder = tmp_path / "frames"
    folder.mkdir()
    png = _huge_png(folder, 30_000, 30_000)
    video = png if where == "file" else folder
    peak = tmp_path / "peak-kb"
    p = subprocess.run([sys.executable, "-c", PEAK_WRAPPER, str(peak), "run", "--check", "--no-voice", "--log-dir",
                        str(tmp_path / "logs"), "--video", str(video)], capture_output=True, text=True, timeout=120,
                       stdin=subprocess.DEVNULL)
    said = f"{png}: more than 179 Mpx; images are read up to 50 Mpx"
    expect = f"--video {said}" if where == "file" else f"--video {folder}: no image that may be read: {said}"
    problems = [x for x in p.stdout.splitlines() if "Mpx" in x]
    assert p.returncode == 1 and problems == [expect], (p.stdout, p.stderr)
    assert "run --check: 1 problem(s)" in p.stdout and "Traceback" not in p.stdout + p.stderr
    assert int(peak.read_text()) < 600 * 1024, f"peak {int(peak.read_text()) / 1024:.0f} MB"


OPENCV_DECODES = ("import sys\nimport seagr\nimport cv2\nimport numpy as np\n"  # seagr first: it sets OpenCV's cap
                  "try:\n    image = cv2.imdecode(np.fromfile(sys.argv[1], dtype=np.uint8), cv2.IMREAD_GRAYSCALE)\n"
                  "    print(f'{image.shape[1]}x{image.shape[0]}')\n"
                  "except cv2.error as exc:\n    print('refused' if 'CV_IO_MAX_IMAGE_PIXELS' in str(exc) else exc)\n")


def test_opencv_itself_refuses_more_pixels_than_seagr_reads(tmp_path):
    """A header Pillow cannot read leaves OpenCV's cap: seagr sets it to its own bound (a complete 60 Mpx PNG)."""
    import os
    import struct
    import subprocess
    import sys
    import zlib
    w, h = 10_000, 6_000
    z = zlib.compressobj(9)
    data = b"".join(z.compress(b"\x00" * (1 + w)) for _ in range(h)) + z.flush()
    png = tmp_path / "60mpx.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"".join(struct.pack(">I", len(d)) + k + d + struct.pack(">I", zlib.crc32(k + d))
                    for k, d in ((b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)), (b"IDAT", data), (b"IEND", b""))))
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_IO_MAX_IMAGE_PIXELS"}
    run = [sys.executable, "-c", OPENCV_DECODES, str(png)]
    capped = subprocess.run(run, capture_output=True, text=True, timeout=60, env=env)
    opencv_default = subprocess.run(run, capture_output=True, text=True, timeout=60,
                                    env=env | {"OPENCV_IO_MAX_IMAGE_PIXELS": str(1 << 30)})
    assert capped.stdout.strip() == "refused", capped.stderr
    assert opencv_default.stdout.strip() == f"{w}x{h}", opencv_default.stderr  # the same file decodes under OpenCV's own cap


def test_fifos_and_codecs_are_refused_by_run_check(capsys, tmp_path):
    reg, cat = _fifo(tmp_path, "reg.csv"), _fifo(tmp_path, "cat.toml")
    rc, out = check(capsys, tmp_path, "--attendees", reg, "--cultures", cat)
    assert rc == 1 and f"{reg}: is a FIFO, not a regular file" in out and f"{cat}: is a FIFO, not a regular file" in out
    video = _fifo(tmp_path, "clip.mp4")
    rc, out = run_cli(capsys, "run", "--check", "--log-dir", tmp_path / "logs", "--no-voice", "--video", video)
    assert rc == 1 and f"--video {video}: is a FIFO, not a regular file (give a file)" in out, out
    ok = write(tmp_path, "ok.csv", HEADER + "A1,a,JP,,,yes\n")
    rc, out = check(capsys, tmp_path, "--attendees", ok, "--encoding", "rot13")
    assert rc == 1 and "--encoding 'rot13': not a text encoding (e.g. utf-8, cp1252, latin-1, utf-16)" in out, out
    assert "Traceback" not in out


def test_another_programs_sqlite_file_is_not_a_venue_queue(capsys, tmp_path):
    import sqlite3
    from pathlib import Path

    from seagr.venue.options import VenueError
    from seagr.venue.outbox import Outbox
    other = tmp_path / "app.db"
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE seen (day TEXT, who TEXT)")
    db.commit()
    db.close()
    rc, out = check(capsys, tmp_path, "--mqtt", "mqtt://127.0.0.1:1", "--venue", "hall", "--robot-id", "r1",
                    "--venue-queue", other)
    assert rc == 1 and f"--venue-queue {other}: is not a SEAGR venue queue (it holds the tables seen); give a new file" in out, out
    with pytest.raises(VenueError, match="is not a SEAGR venue queue"):
        Outbox(other)
    assert sqlite3.connect(other).execute("SELECT name FROM sqlite_master").fetchall() == [("seen",)]  # untouched
    fresh = Path(tmp_path / "q.sqlite")
    Outbox(fresh).close()
    Outbox(fresh).close()  # its own file opens again
    rc, out = check(capsys, tmp_path, "--mqtt", "mqtt://127.0.0.1:1", "--venue", "hall", "--robot-id", "r1",
                    "--venue-queue", fresh)
    assert "venue queue" not in out, out
