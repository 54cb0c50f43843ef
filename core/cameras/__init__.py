"""Camera models (pinhole + radial-tangential, Kannala-Brandt, Scaramuzza omnidirectional),
their loaders from each dataset's calibration format, and undistortion to a pinhole.

Every model is a frozen dataclass with `width`, `height`, `project(points[..., 3]) ->
pixels[..., 2]`, `unproject(pixels[..., 2]) -> unit rays[..., 3]`, `scaled(sx, sy)`,
`cropped(x0, y0, w, h)` and `to_dict()`; `camera_from_dict` rebuilds any of them.
Pixels follow OpenCV (0-based, centres at integers); the camera frame is x right, y down,
z forward.
"""

from prism.core.cameras._common import scaled_K
from prism.core.cameras.dicts import MODELS, camera_from_dict
from prism.core.cameras.kannala_brandt import KannalaBrandt
from prism.core.cameras.loaders import (
    load_c3vd_calibration,
    load_camera_yaml,
    load_endomapper_xml,
    load_opencv_fisheye_yaml,
    save_camera_yaml,
)
from prism.core.cameras.omnidir import Omnidirectional
from prism.core.cameras.pinhole import PinholeRadTan, pinhole_from_K
from prism.core.cameras.remap import (
    INVALID_COORDINATE,
    build_remap,
    convert_maps_fixed_point,
    given_target_pinhole,
    remap_image,
    source_target_pinhole,
    source_pinhole,
)

__all__ = [
    "INVALID_COORDINATE",
    "KannalaBrandt",
    "MODELS",
    "Omnidirectional",
    "PinholeRadTan",
    "build_remap",
    "camera_from_dict",
    "convert_maps_fixed_point",
    "given_target_pinhole",
    "load_c3vd_calibration",
    "load_camera_yaml",
    "load_endomapper_xml",
    "load_opencv_fisheye_yaml",
    "pinhole_from_K",
    "remap_image",
    "save_camera_yaml",
    "scaled_K",
    "source_pinhole",
    "source_target_pinhole",
]
