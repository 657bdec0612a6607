"""What run, demo and sim share: the inputs of a session (catalogue, registry, settings), loaded and checked (file:line: problem)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from ..greeting.culture import Catalogue, CatalogueError, load_catalogue
from ..greeting.preferences import preference_name
from ..greeting.registry import MAX_BLANK_SHOWN, Registry, RegistryError
from ..greeting.yes_no import accepted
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
            notes = [f"{attendees}: {n}" for n in registry.notes] + [f"{attendees}: {n}" for n in tally_notes(registry)]
        except RegistryError as exc:
            problems += exc.problems
        if any(": face_analysis_consent: " in p and "is not yes or no" in p for p in problems + skipped):
            notes.append(f"face_analysis_consent takes (casefolded) {accepted()}; blank is no answer (analysed only "
                         "under --face-analysis signage; an explicit no never is)")
    return Inputs(catalogue, registry, settings, problems, (time.perf_counter() - t0) * 1000.0, skipped, bad_rows, notes)


def tally_notes(registry: Registry) -> list[str]:
    """What the registry holds, for run --check: consents, languages, greeting preferences, blank nationalities."""
    tally, blank = registry.tally()

    def counts(field: str, none: str, top: int = 8) -> str:
        """The field's values, most frequent first (the rest summed)."""
        common = tally[field].most_common()
        shown = [f"{none if v is None else preference_name(v) if hasattr(v, 'name') else v} {n}" for v, n in common[:top]]
        rest = sum(n for _, n in common[top:])
        return ", ".join(shown + ([f"{len(common) - top} other(s) {rest}"] if rest else [])) or "-"

    consent = tally["face_analysis_consent"]
    out = [f"{len(registry)} attendee(s); face analysis consent: yes {consent[True]}, no {consent[False]}, "
           f"blank {consent[None]}",
           f"preferred languages: {counts('preferred_language', '(blank: its culture language)')}",
           f"greeting preferences: {counts('greeting_preference', '(blank: its culture gesture)')}"]
    n_blank = tally["nationality"][None]
    if n_blank:
        more = f" and {n_blank - len(blank)} more" if n_blank > MAX_BLANK_SHOWN else ""
        out.append(f"{n_blank} attendee(s) with a blank nationality (greeted with the neutral greeting): "
                   f"{', '.join(blank)}{more}")
    return out
