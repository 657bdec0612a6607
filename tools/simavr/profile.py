"""Instructions per function in the longest main-loop iteration, from a SEAGR_SIMAVR_PROFILE file and the ELF's symbols."""
from __future__ import annotations

import argparse
import bisect
import subprocess
import sys
from collections import Counter


def functions(elf: str) -> tuple[list[int], list[str]]:
    """Start addresses and names of the ELF's text symbols, sorted."""
    out = subprocess.run(["avr-nm", "-n", elf], check=True, capture_output=True, text=True).stdout
    syms = sorted((int(p[0], 16), p[2]) for p in (line.split() for line in out.splitlines())
                  if len(p) == 3 and p[1] in "tTwW" and int(p[0], 16) < 0x800000)
    return [a for a, _ in syms], [n for _, n in syms]


def main() -> int:
    """Print the functions that took the most instructions in the longest loop iteration."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("profile", help="file written by seagr-simavr with SEAGR_SIMAVR_PROFILE=FILE")
    ap.add_argument("--elf", default="build/avr/seagr.elf")
    ap.add_argument("--top", type=int, default=15)
    args = ap.parse_args()
    addrs, names = functions(args.elf)
    per_fn: Counter[str] = Counter()
    try:
        lines = open(args.profile).read().split("\n")
    except OSError as exc:
        print(f"profile: cannot read {args.profile}: {exc.strerror}", file=sys.stderr)
        return 2
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            addr_hex, count = line.split()
            addr = int(addr_hex, 16)
            i = bisect.bisect_right(addrs, addr) - 1
            per_fn[names[i] if i >= 0 else "?"] += int(count)
        except ValueError:
            print(f"profile: {args.profile}:{n}: expected `<hex address> <count>`", file=sys.stderr)
            return 2
    total = sum(per_fn.values())
    print(f"{total} instructions in the longest loop iteration")
    for name, count in per_fn.most_common(args.top):
        print(f"{count:8d} {100.0 * count / max(total, 1):5.1f}%  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
