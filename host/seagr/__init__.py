"""SEAGR host: perception, culture selection, speech and the link to the greeting robot's firmware."""

__version__ = "0.1.0"

import os as _os

# OpenCV reads this when it is first imported: its own warnings (e.g. "can't open camera by index") stay off
# stderr, since seagr-host says what went wrong itself (OPENCV_LOG_LEVEL=WARNING in the environment shows them).
_os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
# The most pixels an image file may have (perception/image_file.py checks its header first); OpenCV's own cap
# (about 1 Gpx by default) is set to it for the images whose header Pillow cannot read.
MAX_IMAGE_PIXELS = 50_000_000  # 50 Mpx: above any camera or phone photo (decoding 50 Mpx takes about 150 MB)
_os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_IMAGE_PIXELS))
