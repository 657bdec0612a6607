"""What the run, demo and sim subcommands share: loading and checking inputs, HELLO as text (the greeting session itself is seagr.session)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from . import _protocol as P
from .culture import Catalogue, CatalogueError, load_catalogue
from .orchestrator import Settings
from .registry import Registry, RegistryError


@dataclass
class Inputs:
    """Everything a greeting session needs besides the port, loaded and checked."""

    catalogue: Catalogue
    registry: Registry | None
    settings: Settings
    problems: list[str] = field(default_factory=list)
    registry_ms: float = 0.0  # time to load and check the registry
    skipped: list[str] = field(default_factory=list)  # registry rows skipped (file:line: field: problem)
    bad_rows: int = 0
    notes: list[str] = field(default_factory=list)  # how the registry was read


def load_inputs(attendees: str | None, cultures: list[str] | None, settings: Settings, encoding: str | None = None,
                columns: dict[str, str] | None = None, preset: str | None = None, strict: bool = True) -> Inputs:
    """Load the catalogue and the registry; every problem is collected (file:line: field: problem).

    Without strict, bad registry rows are skipped: the good ones load and the bad ones are in skipped.
    """
    problems: list[str] = list(settings.check())
    try:
        catalogue = load_catalogue(cultures or [])
    except CatalogueError as exc:
        problems += str(exc).splitlines()
        catalogue = Catalogue.default()
    registry = None
    t0 = time.perf_counter()
    skipped: list[str] = []
    notes: list[str] = []
    bad_rows = 0
    if attendees:
        try:
            registry = Registry.load(attendees, catalogue, encoding=encoding, columns=columns, preset=preset,
                                     strict=strict)
            skipped, bad_rows = registry.problems, registry.bad_rows
            notes = [f"{attendees}: {n}" for n in registry.notes]
        except RegistryError as exc:
            problems += exc.problems
    return Inputs(catalogue, registry, settings, problems, (time.perf_counter() - t0) * 1000.0, skipped, bad_rows, notes)


def describe_hello(hello: P.Hello) -> str:
    """HELLO as one line."""
    caps = [c.name.lower() for c in P.Capability if hello.capabilities & c]
    return (f"firmware {hello.fw_version >> 8}.{hello.fw_version & 0xFF}, protocol v{hello.proto_version}, "
            f"schema 0x{hello.schema_hash:08X}, {hello.culture_count} cultures, "
            f"capabilities {', '.join(caps) or 'none'}")


def wait_until(pred: Callable[[], bool], timeout_s: float) -> bool:
    """Poll pred every 10 ms until true or timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()
