"""What run, demo and sim share: the inputs of a session (catalogue, registry, settings), loaded and checked (file:line: problem)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from ..greeting.culture import Catalogue, CatalogueError, load_catalogue
from ..greeting.registry import Registry, RegistryError
from .settings import Settings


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
