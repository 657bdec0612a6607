"""The size bound of an image file, read from its header before anything decodes it (sources.read_image calls it)."""
from __future__ import annotations

import warnings
from pathlib import Path

from .. import MAX_IMAGE_PIXELS as MAX_PIXELS
from ..paths import special_file

MAX_SIDE_PX = 20_000     # a side longer than this is no photo (zxing-cpp refuses images over 65,535 px after upscaling)


def image_file_problem(path: str | Path) -> str | None:
    """Why the image file at path is refused before decoding (not a regular file, too many pixels, a side too long),
    None when it may be decoded. The size comes from the header (Pillow reads it without decoding the pixels)."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.exists():
        return f"{p}: no such file"
    if (special := special_file(p)) is not None:
        return special
    if not p.is_file():
        return f"{p}: is a directory, not an image file"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(p) as im:
                w, h = im.size
    except Image.DecompressionBombError:
        return f"{p}: more than {2 * Image.MAX_IMAGE_PIXELS / 1e6:.0f} Mpx; images are read up to {MAX_PIXELS / 1e6:.0f} Mpx"
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None  # not a header Pillow knows: OpenCV says whether it can decode it
    if w * h > MAX_PIXELS:
        return f"{p}: {w}x{h} px is {w * h / 1e6:.0f} Mpx; images are read up to {MAX_PIXELS / 1e6:.0f} Mpx (scale it down first)"
    if max(w, h) > MAX_SIDE_PX:
        return f"{p}: {w}x{h} px: a side over {MAX_SIDE_PX} px is not a photo (crop or scale it first)"
    return None

