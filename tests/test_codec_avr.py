"""The C codec compiled for the ATmega328P and run on simavr: CRC check value and a decoded frame of each size."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ELF = Path(__file__).resolve().parent.parent / "build" / "avr" / "bench_codec.elf"


def test_avr_build_of_codec_checks_crc_and_decodes():
    assert ELF.exists(), "build/avr/bench_codec.elf missing: run make test (it builds it)"
    out = subprocess.run(["simavr", "-m", "atmega328p", "-f", "16000000", str(ELF)],
                         capture_output=True, text=True, timeout=60)
    text = re.sub(r"\x1b\[[0-9;]*m", "", out.stdout + out.stderr)
    assert "CRC-16/CCITT-FALSE check 0x29B1" in text, text
    decoded = re.findall(r"AVR codec: (\w+) \d+ B wire: .* ok=(\d)", text)
    assert [name for name, _ok in decoded] == ["GREET", "STATUS", "largest"], text
    assert all(ok == "1" for _name, ok in decoded), text
