"""SEAGR host: perception, culture selection, speech and the link to the greeting robot's firmware."""

__version__ = "0.1.0"

import os as _os

# OpenCV reads this when it is first imported: its own warnings (e.g. "can't open camera by index") stay off
# stderr, since seagr-host says what went wrong itself (OPENCV_LOG_LEVEL=WARNING in the environment shows them).
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
