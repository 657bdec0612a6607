"""The host's settings of one deployment: timing and policy of greeting."""
from __future__ import annotations

from dataclasses import dataclass

from .. import _protocol as P
from ..greeting.decide import FACE_POLICIES

HOST_TIMEOUT_MARGIN_MS = 400  # GREET goes out at least this long before the board gives up and falls back
MIN_DEADLINE_MS = 150  # below this there is no time to read a badge at all


@dataclass
class Settings:
    """Timing and policy of one deployment."""

    badge_window_ms: int = 600  # read the badge for at most this long after zone entered
    badge_min_votes: int = 2  # frames that must agree on a badge id
    emotion_frames: int = 5  # frames with a face averaged for the emotion
    greet_deadline_ms: int = 1000  # GREET is sent by this time after zone entered (before the firmware's host_timeout_ms)
    face_policy: str = "consent"
    venue_language: str = "en"
    emotion_threshold: float = 0.5
    status_poll_ms: int = 200  # STATUS for the timeline (distance, gate); 0 = never
    track_settle_ms: int = 800  # a face followed this long without a badge read has none: decide at once
    camera_fov_deg: float = 60.0  # horizontal field of view, for matching a face's size to the sonar's distance

    def check(self) -> list[str]:
        """Problems with these settings, as sentences."""
        problems = []
        if self.face_policy not in FACE_POLICIES:
            problems.append(f"face-analysis policy {self.face_policy!r} is not one of {', '.join(FACE_POLICIES)}")
        if not 0 < self.badge_window_ms < self.greet_deadline_ms:
            problems.append(f"badge window {self.badge_window_ms} ms must be positive and below the GREET deadline")
        if not 0 < self.greet_deadline_ms <= 1300:
            problems.append(f"GREET deadline {self.greet_deadline_ms} ms must leave margin before the firmware's {P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default} ms host timeout")
        if self.emotion_frames < 1 or self.badge_min_votes < 1:
            problems.append("emotion frames and badge votes must be at least 1")
        if not 10.0 <= self.camera_fov_deg <= 170.0:
            problems.append(f"camera field of view {self.camera_fov_deg} degrees must be between 10 and 170")
        return problems
