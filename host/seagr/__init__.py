"""SEAGR host: perception, culture selection, speech and the link to the greeting robot's firmware."""

__version__ = "0.1.0"

import os as _os

# OpenCV reads these when it is first imported or used: its own warnings (e.g. "can't open camera by index") stay
# off stderr, since seagr-host says what went wrong itself; an image over 50 Mpx is refused before it is decoded.
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
