"""The scope's field of view as an image mask: circle, octagon or the whole image.

Shapes are centred on the image centre ((W - 1) / 2, (H - 1) / 2), pixel centres at
integers:

- "circle": the largest centred circle, radius min(W, H) / 2 (Olympus-style round field);
- "octagon": the full image with its corners cut, |du| / (W/2) + |dv| / (H/2) <= 1.65
  (the shape of C3VD's and Hyper-Kvasir's fields);
- "none": every pixel.
"""

from __future__ import annotations

import numpy as np

from prism.core.errors import InputError

FIELDS = ("circle", "octagon", "none")
OCTAGON_CUT = 1.65


def field_mask(width: int, height: int, field: str) -> np.ndarray:
    """(height, width) uint8 mask, 1 inside the scope's field of view.

    Args:
        width, height: image size, pixels.
        field: "circle", "octagon" or "none".
    """
    if field not in FIELDS:
        raise InputError("field", f"expected one of {', '.join(FIELDS)}, got {field!r}")
    if width <= 0 or height <= 0:
        raise InputError("field", f"image size must be positive, got {width}x{height}")
    du = np.abs(np.arange(width) - (width - 1) / 2.0)[None, :]
    dv = np.abs(np.arange(height) - (height - 1) / 2.0)[:, None]
    if field == "none":
        inside = np.ones((height, width), dtype=bool)
    elif field == "circle":
        r = min(width, height) / 2.0
        inside = du * du + dv * dv <= r * r
    else:
        inside = du / (width / 2.0) + dv / (height / 2.0) <= OCTAGON_CUT
    return inside.astype(np.uint8)
