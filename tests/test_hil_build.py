"""The AVR build: the size budget check of `make firmware` bites, and the flashed binary links nothing that blocks or allocates."""
from __future__ import annotations

import subprocess

import pytest

from hil import ELF, ROOT, require_binaries

HEX = ELF.with_suffix(".hex")


def symbols() -> set[str]:
    """Every symbol name in the ELF."""
    out = subprocess.run(["avr-nm", str(ELF)], check=True, capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


@pytest.mark.parametrize("limit", ["AVR_FLASH_MAX=4096", "AVR_RAM_MAX=256"])
def test_make_firmware_fails_over_budget(limit):
    """With a budget below the binary's size, `make firmware` fails and says which budget."""
    require_binaries()
    r = subprocess.run(["make", "-s", "firmware", limit], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "BUDGET EXCEEDED" in r.stderr
    ok = subprocess.run(["make", "-s", "firmware"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "static RAM" in ok.stdout


def test_binary_links_nothing_that_blocks_or_allocates():
    """No delay(), pulseIn(), heap or Arduino HardwareSerial (whose write blocks when full) in the binary."""
    require_binaries()
    syms = symbols()
    for bad in ("delay", "delayMicroseconds", "pulseIn", "pulseInLong", "malloc", "free", "realloc",
                "_ZN14HardwareSerial5writeEh", "Serial"):
        assert bad not in syms, f"{bad} is linked into the firmware"
    for needed in ("__vector_1", "__vector_11", "__vector_12", "__vector_18", "__vector_19"):
        assert needed in syms, f"{needed} missing (the INT0, TIMER1_COMPA/B and USART RX/UDRE handlers)"


def test_hex_is_the_elf_for_the_atmega328p(tmp_path):
    """The .hex that `make flash` uploads is the ELF's flash image, for the ATmega328P."""
    require_binaries()
    head = subprocess.run(["avr-objdump", "-f", str(ELF)], check=True, capture_output=True, text=True).stdout
    assert "architecture: avr:5" in head  # the ATmega328P's core
    image = tmp_path / "flash.bin"
    subprocess.run(["avr-objcopy", "-O", "binary", "-R", ".eeprom", str(ELF), str(image)], check=True)
    flash = image.read_bytes()
    data = bytearray()
    for line in HEX.read_text().splitlines():
        n, kind = int(line[1:3], 16), int(line[7:9], 16)
        if kind == 0:
            data += bytes.fromhex(line[9:9 + 2 * n])
    assert bytes(data) == flash
