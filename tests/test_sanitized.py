"""Runs tests/sanitized in its own process with the ASan/UBSan runtime preloaded, and requires it to pass."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def sanitizer_runtime() -> str:
    """LD_PRELOAD value for gcc's ASan and UBSan runtimes (ctypes-loaded code needs them first)."""
    libs = []
    for name in ("libasan.so", "libubsan.so"):
        path = subprocess.run(["gcc", f"-print-file-name={name}"], capture_output=True, text=True).stdout.strip()
        assert os.path.isabs(path), f"gcc has no {name}"
        libs.append(path)
    return ":".join(libs)


def test_sanitized_suite_passes():
    env = dict(os.environ, SEAGR_SANITIZED="1", LD_PRELOAD=sanitizer_runtime(),
               ASAN_OPTIONS="detect_leaks=0:abort_on_error=1", UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1")
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/sanitized"],
                            cwd=ROOT, env=env, capture_output=True, text=True)
    print(result.stdout[-4000:], result.stderr[-4000:])
    assert result.returncode == 0, "sanitized suite failed (output above)"
    assert "ERROR: AddressSanitizer" not in result.stderr and "runtime error" not in result.stderr
