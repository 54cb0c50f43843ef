"""Camera loaders: each dataset's own calibration format, and the project's camera YAML.

Project camera YAML (`load_camera_yaml` / `save_camera_yaml`)
-------------------------------------------------------------
One mapping: `model`, the image size `width` and `height` (pixels of the image the
intrinsics describe), and the model's parameters by name. Pixels are 0-based with pixel
centres at integers (OpenCV); the camera frame is x right, y down, z forward. An unknown
model, a missing required parameter or an unknown key is an error naming the file and the
field. Examples, one per model:

    # Pinhole with OpenCV radial-tangential distortion (cv2.projectPoints' model).
    # fx, fy, cx, cy in pixels; k1, k2, p1, p2, k3 are optional and default to 0
    # (all zero: a plain, distortion-free pinhole).
    model: pinhole
    width: 288
    height: 288
    fx: 213.95
    fy: 213.84
    cx: 142.21
    cy: 146.06
    k1: -0.42234
    k2: 0.10654
    p1: 0.0
    p2: 0.0
    k3: 0.0

    # Kannala-Brandt fisheye (cv2.fisheye's model); all parameters required.
    # theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    model: kannala_brandt
    width: 1440
    height: 1080
    fx: 726.7941
    fy: 727.7907
    cx: 742.7416
    cy: 542.1428
    k1: -0.1289632
    k2: -0.006051189
    k3: 0.001660961
    k4: -7.847858e-05

    # Scaramuzza omnidirectional (OCamCalib; C3VD). cx, cy 0-based pixels; poly is
    # [a0, a1, a2, ...] of f(rho) (a0 > 0, z forward); c, d, e the stretch matrix
    # (optional, default 1, 0, 0): [[c, d], [e, 1]] with stretch_order row-major (the
    # default), [[c, e], [d, 1]] with column-major (C3VD's renderer; see omnidir.py).
    model: omnidirectional
    width: 1350
    height: 1080
    cx: 678.544839263292
    cy: 542.975887548343
    poly: [769.243600037458, 0.0, -0.000812770624150226, 6.25674244578925e-07, -1.1966218214428e-09]
    c: 0.99998688224999
    d: 0.00288273829525059
    e: -0.00296316513429569
    stretch_order: column-major

Numbers may be written in any YAML or Python float form (`1e-5` is read as a number, not
as the string YAML 1.1 would make of it).

Dataset formats
---------------
- C3VD `cfhq190l_omnidirectional_values.txt` (`load_c3vd_calibration`).
- EndoMapper `Endoscope_XX_geometrical.xml`, calibu's kb4 model (`load_endomapper_xml`).
- OpenCV / ORB-SLAM3 YAML files with a Kannala-Brandt camera (`load_opencv_fisheye_yaml`).
"""

from __future__ import annotations

import logging
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from prism.core.cameras.dicts import camera_from_dict
from prism.core.cameras.kannala_brandt import KannalaBrandt
from prism.core.cameras.omnidir import Omnidirectional
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

__all__ = [
    "C3VD_FILE_COLUMNS",
    "load_c3vd_calibration",
    "load_camera_yaml",
    "load_endomapper_xml",
    "load_opencv_fisheye_yaml",
    "save_camera_yaml",
]


# ---------------------------------------------------------------------------- YAML plumbing
class _Loader(yaml.SafeLoader):
    """SafeLoader that reads every float spelling as a float and understands !!opencv-matrix."""


# YAML 1.1 reads a float only with a dot and a signed exponent ("1.0e-05"); people also write
# "1e-5", which would come back as a string. Replace the float resolver by a liberal one,
# appended after the int resolver so that "288" stays an int.
_FLOAT_RE = re.compile(r"^[-+]?(?:\d[\d_]*\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$")
_FLOAT_TAG = "tag:yaml.org,2002:float"
_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(_FLOAT_TAG, _FLOAT_RE, list("-+0123456789."))


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    m = loader.construct_mapping(node, deep=True)
    data = np.asarray(m.get("data", []), dtype=np.float64)
    rows, cols = int(m.get("rows", 0)), int(m.get("cols", 0))
    if data.size != rows * cols:
        raise yaml.constructor.ConstructorError(None, None, f"opencv-matrix has {data.size} values, "
                                                f"expected rows*cols = {rows}*{cols}", node.start_mark)
    return data.reshape(rows, cols)


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)
_Loader.add_constructor("!opencv-matrix", _opencv_matrix)


def _read_yaml(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as err:
        raise InputError(path, f"cannot read the file ({err.strerror})") from None
    # OpenCV's FileStorage writes "%YAML:1.0", which is not a valid YAML directive.
    text = re.sub(r"^%YAML:\s*1\.\d+\s*$", "", text, count=1, flags=re.M)
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as err:
        raise InputError(path, f"not valid YAML: {err}".replace("\n", " ")) from None


# ---------------------------------------------------------------------------- project YAML
def load_camera_yaml(path: str | os.PathLike):
    """Load a camera from the project's camera YAML (format in the module docstring).

    Raises:
        InputError: unreadable file, unknown model, missing or unknown field, bad value.
    """
    path = Path(path)
    data = _read_yaml(path)
    if not isinstance(data, dict):
        raise InputError(path, f"expected a mapping with 'model', 'width', 'height' and parameters, "
                               f"got {type(data).__name__}")
    return camera_from_dict(data, source=str(path))


def save_camera_yaml(camera, path: str | os.PathLike) -> Path:
    """Write `camera` as the project's camera YAML; `load_camera_yaml` reads it back exactly.

    Returns:
        The path written.
    """
    path = Path(path)
    d = camera.to_dict()
    # Floats are written with repr precision (yaml does), so the round trip is bit-exact.
    text = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------- C3VD
C3VD_FILE_COLUMNS = ("width", "height", "cx", "cy", "a0", "a2", "a3", "a4", "e", "f", "g")


def _parse_c3vd_header(source: Path, line: str) -> None:
    names = tuple(line.lower().split())
    if names != C3VD_FILE_COLUMNS:
        raise InputError(source, f"header {line.strip()!r} is not the C3VD omnidirectional format; "
                                 f"expected columns {' '.join(C3VD_FILE_COLUMNS)}")


def load_c3vd_calibration(path: str | os.PathLike) -> Omnidirectional:
    """Load C3VD's released omnidirectional calibration (`cfhq190l_omnidirectional_values.txt`).

    The file is one line of 11 numbers, `width height cx cy a0 a2 a3 a4 e f g` (the header is
    in the sibling `*_format.txt`, or may be the file's first line; either is checked when
    present). Conversions to this package's model, which give exactly C3VD's official constants
    (`prism.datasets.c3vd.C3VD_CAMERA`):

    - cx, cy are 1-based (OCamCalib is MATLAB code): 1 is subtracted from each.
    - The centre is already in (u, v) order: the header says `cx cy` and cx (679.5) is the
      middle of the 1350 px width, so OCamCalib's row/column (xc/yc) swap of its own
      `calib_results.txt` does not apply to it.
    - `e f g` are C3VD's stretch entries c, d, e, in that order (the names of C3VD's example
      loader and of its renderer's `Intrinsics(..., c, d, e)`). The matrix is built as the
      renderer builds it, `glm::mat2(c, d, e, 1)`, column-major: [[c, e], [d, 1]]
      (`stretch_order="column-major"`), because the renderer made the depth maps; C3VD's
      Python example reads the same numbers as [[c, d], [e, 1]]. Why: `omnidir`'s module doc.
    - a1 is not stored (OCamCalib fixes it to 0) and is inserted as 0.

    Raises:
        InputError: unreadable file, wrong header, not 11 numbers, or a centre outside the image.
    """
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as err:
        raise InputError(path, f"cannot read the file ({err.strerror})") from None
    if lines and not re.match(r"^\s*[-+.\d]", lines[0]):
        _parse_c3vd_header(path, lines[0])
        lines = lines[1:]
    else:
        fmt = path.with_name(path.name.replace("_values", "_format"))
        if fmt != path and fmt.is_file():
            header = [ln for ln in fmt.read_text().splitlines() if ln.strip()]
            _parse_c3vd_header(fmt, header[0] if header else "")
    if len(lines) != 1:
        raise InputError(path, f"expected one line of {len(C3VD_FILE_COLUMNS)} numbers, found {len(lines)} lines")
    tokens = lines[0].split()
    if len(tokens) != len(C3VD_FILE_COLUMNS):
        raise InputError(path, f"expected {len(C3VD_FILE_COLUMNS)} numbers ({' '.join(C3VD_FILE_COLUMNS)}), "
                               f"found {len(tokens)}")
    values: dict[str, float] = {}
    for name, token in zip(C3VD_FILE_COLUMNS, tokens):
        try:
            values[name] = float(token)
        except ValueError:
            raise InputError(path, f"column {name!r}: {token!r} is not a number") from None
        if not math.isfinite(values[name]):
            raise InputError(path, f"column {name!r}: {token!r} is not finite")
    width, height = values["width"], values["height"]
    if width != int(width) or height != int(height) or width <= 0 or height <= 0:
        raise InputError(path, f"width/height must be positive integers, got {width} x {height}")
    cx, cy = values["cx"] - 1.0, values["cy"] - 1.0
    if not (0 <= cx < width and 0 <= cy < height):
        raise InputError(path, f"centre ({cx}, {cy}) (0-based) is outside the {int(width)}x{int(height)} image; "
                               "are cx and cy swapped?")
    return Omnidirectional(
        width=int(width), height=int(height), cx=cx, cy=cy,
        poly=(values["a0"], 0.0, values["a2"], values["a3"], values["a4"]),
        c=values["e"], d=values["f"], e=values["g"], stretch_order="column-major",
    )


# ---------------------------------------------------------------------------- EndoMapper XML
_KB4_TYPE = "calibu_fu_fv_u0_v0_kb4"


def _xml_vector(source: Path, element: ET.Element | None, name: str, size: int) -> list[float]:
    if element is None or element.text is None:
        raise InputError(source, f"missing element <{name}>")
    text = element.text.strip()
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1]
    tokens = [t for t in re.split(r"[;,\s]+", text) if t]
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise InputError(source, f"<{name}> must hold numbers, got {element.text.strip()!r}") from None
    if len(values) != size:
        raise InputError(source, f"<{name}> must hold {size} numbers, found {len(values)}")
    return values


def load_endomapper_xml(path: str | os.PathLike) -> KannalaBrandt:
    """Load an EndoMapper `Endoscope_XX_geometrical.xml` (calibu format, Kannala-Brandt).

    Expected content: a `<camera_model type="calibu_fu_fv_u0_v0_kb4">` element with
    `<width>`, `<height>` and `<params> [ fu; fv; u0; v0; k1; k2; k3; k4 ] </params>`.
    calibu's u0, v0 are 0-based with pixel centres at integers, like OpenCV's (the same
    Endoscope_03 values appear in EndoMapper's ORB-SLAM3 YAML), so no offset is applied.
    Optional `<right>`, `<down>`, `<forward>` axes must be the vision frame (x right, y down,
    z forward), which is this package's camera frame.

    Raises:
        InputError: unreadable or malformed XML, another camera type, missing or bad elements.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as err:
        raise InputError(path, f"cannot read the file ({err.strerror})") from None
    except ET.ParseError as err:
        raise InputError(path, f"not valid XML: {err}") from None
    model = root if root.tag == "camera_model" else root.find(".//camera_model")
    if model is None:
        raise InputError(path, "no <camera_model> element")
    kind = model.get("type")
    if kind != _KB4_TYPE:
        raise InputError(path, f"<camera_model type={kind!r}>: expected {_KB4_TYPE!r} (Kannala-Brandt)")
    width = _xml_vector(path, model.find("width"), "width", 1)[0]
    height = _xml_vector(path, model.find("height"), "height", 1)[0]
    if width != int(width) or height != int(height) or width <= 0 or height <= 0:
        raise InputError(path, f"<width>/<height> must be positive integers, got {width} x {height}")
    for name, expected in (("right", [1, 0, 0]), ("down", [0, 1, 0]), ("forward", [0, 0, 1])):
        element = model.find(name)
        if element is not None and _xml_vector(path, element, name, 3) != expected:
            raise InputError(path, f"<{name}> is {element.text.strip()}, expected {expected}: only the vision "
                                   "frame (x right, y down, z forward) is supported")
    fu, fv, u0, v0, k1, k2, k3, k4 = _xml_vector(path, model.find("params"), "params", 8)
    try:
        return KannalaBrandt(int(width), int(height), fu, fv, u0, v0, k1, k2, k3, k4)
    except InputError as err:
        raise InputError(path, err.problem) from None


# ---------------------------------------------------------------------------- OpenCV / ORB-SLAM3 YAML
def _first_key(data: dict, keys: tuple[str, ...]):
    for key in keys:
        if key in data:
            return key, data[key]
    return None, None


def _yaml_number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(path, f"field {key!r} must be a finite number, got {value!r}")
    return float(value)


def load_opencv_fisheye_yaml(
    path: str | os.PathLike, width: int | None = None, height: int | None = None
) -> KannalaBrandt:
    """Load a Kannala-Brandt camera from an OpenCV FileStorage YAML (`%YAML:1.0`).

    Supported layouts:

    - ORB-SLAM3 settings: `Camera1.fx` ... `Camera1.k4` (or the older `Camera.fx` ...),
      `Camera.width`, `Camera.height`, `Camera.type: "KannalaBrandt8"`.
    - NR-SLAM-style settings: `Camera.fx` ... with the coefficients named `Camera.k0` ...
      `Camera.k3` (0-based names for the same k1 ... k4) and `Camera.model`.
    - OpenCV matrices: `K` or `camera_matrix` (3x3 !!opencv-matrix) and `D` or
      `distortion_coefficients` (4 values), `image_width`/`image_height` or `width`/`height`.

    Args:
        path: the YAML file.
        width, height: image size in pixels, for files that do not state it (the NR-SLAM
            file is for 720x540 images). When the file states it too, both must agree.

    Raises:
        InputError: the file names another camera model, a parameter is missing or not a
        number, or the image size is neither in the file nor given.
    """
    path = Path(path)
    data = _read_yaml(path)
    if not isinstance(data, dict):
        raise InputError(path, "expected a YAML mapping of OpenCV FileStorage keys")
    type_key, kind = _first_key(data, ("Camera.type", "Camera.model", "Camera1.type", "camera_model",
                                       "distortion_model"))
    if kind is not None and not re.search(r"kannala|fisheye|equidistant|kb4", str(kind), re.I):
        raise InputError(path, f"field {type_key!r} is {kind!r}; expected a Kannala-Brandt (fisheye) camera")

    matrix_key, K = _first_key(data, ("K", "camera_matrix"))
    if matrix_key is not None:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(path, f"field {matrix_key!r} must be a 3x3 matrix, got shape {K.shape}")
        dist_key, D = _first_key(data, ("D", "distortion_coefficients"))
        if dist_key is None:
            raise InputError(path, "missing field 'D' (or 'distortion_coefficients') next to the camera matrix")
        D = np.asarray(D, dtype=np.float64).ravel()
        if D.size != 4:
            raise InputError(path, f"field {dist_key!r} must hold 4 fisheye coefficients, found {D.size}")
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        ks = [float(v) for v in D]
    else:
        prefix = next((p for p in ("Camera1.", "Camera.") if p + "fx" in data), None)
        if prefix is None:
            raise InputError(path, "missing field 'Camera1.fx' / 'Camera.fx' (or a 'K' matrix)")
        first = 0 if prefix + "k0" in data else 1
        names = ["fx", "fy", "cx", "cy"] + [f"k{first + i}" for i in range(4)]
        values = []
        for name in names:
            key = prefix + name
            if key not in data:
                raise InputError(path, f"missing field {key!r}")
            values.append(_yaml_number(path, key, data[key]))
        fx, fy, cx, cy = values[:4]
        ks = values[4:]

    sizes = []
    for arg, keys in ((width, ("Camera.width", "Camera1.width", "image_width", "width")),
                      (height, ("Camera.height", "Camera1.height", "image_height", "height"))):
        key, value = _first_key(data, keys)
        if key is None:
            if arg is None:
                raise InputError(path, f"the file has no {keys[0]!r}; pass the image size "
                                       "(width=..., height=...) it was calibrated at")
            sizes.append(arg)
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise InputError(path, f"field {key!r} must be a positive integer, got {value!r}")
        if arg is not None and arg != value:
            raise InputError(path, f"field {key!r} is {value} but {arg} was passed")
        sizes.append(value)
    if "Camera.newWidth" in data or "Camera.newHeight" in data:
        logger.info("%s: ignoring Camera.newWidth/newHeight; the camera is for the calibrated %dx%d "
                    "(use .scaled() for a resized stream)", path, sizes[0], sizes[1])
    try:
        return KannalaBrandt(sizes[0], sizes[1], float(fx), float(fy), float(cx), float(cy), *ks)
    except InputError as err:
        raise InputError(path, err.problem) from None
