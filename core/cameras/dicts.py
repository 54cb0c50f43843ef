"""Cameras to and from plain dicts (store attributes, camera YAML files).

`camera.to_dict()` gives {"model": name, "width": ..., "height": ..., params by name};
`camera_from_dict(d)` rebuilds the camera and rejects an unknown model, a missing required
parameter, an unknown parameter or a value of the wrong type, naming the source and field.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

from prism.core.cameras.kannala_brandt import KannalaBrandt
from prism.core.cameras.omnidir import Omnidirectional
from prism.core.cameras.pinhole import PinholeRadTan
from prism.core.errors import InputError

MODELS: dict[str, type] = {cls.MODEL: cls for cls in (PinholeRadTan, KannalaBrandt, Omnidirectional)}


def model_fields(cls: type) -> tuple[list[str], list[str]]:
    """(required, optional) parameter names of a camera class, in constructor order."""
    required, optional = [], []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        (optional if has_default else required).append(f.name)
    return required, optional


def _number(source: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(source, f"field {name!r} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise InputError(source, f"field {name!r} must be finite, got {value!r}")
    return float(value)


def _integer(source: str, name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(source, f"field {name!r} must be a positive integer (pixels), got {value!r}")
    return value


def camera_from_dict(d: Mapping[str, Any], source: str = "camera dict"):
    """Rebuild a camera from `camera.to_dict()` output (or a parsed camera YAML).

    Args:
        d: {"model": "pinhole" | "kannala_brandt" | "omnidirectional", "width", "height", params}.
        source: what to name in errors (the file the dict came from).

    Raises:
        InputError: unknown model, missing or unknown field, or a value of the wrong type.
    """
    if not isinstance(d, Mapping):
        raise InputError(source, f"expected a mapping with a 'model' field, got {type(d).__name__}")
    if "model" not in d:
        raise InputError(source, f"missing field 'model' (one of {sorted(MODELS)})")
    name = d["model"]
    if name not in MODELS:
        raise InputError(source, f"field 'model': unknown camera model {name!r}; expected one of {sorted(MODELS)}")
    cls = MODELS[name]
    required, optional = model_fields(cls)
    for key in d:
        if key != "model" and key not in required and key not in optional:
            raise InputError(source, f"unknown field {key!r} for model {name!r}; "
                                     f"expected {required + optional}")
    for key in required:
        if key not in d:
            raise InputError(source, f"missing field {key!r} for model {name!r}")
    kwargs: dict[str, Any] = {}
    for key in required + optional:
        if key not in d:
            continue
        value = d[key]
        if key in ("width", "height"):
            kwargs[key] = _integer(source, key, value)
        elif key == "poly":
            if not isinstance(value, (list, tuple)) or not value:
                raise InputError(source, f"field 'poly' must be a non-empty list [a0, a1, ...], got {value!r}")
            kwargs[key] = tuple(_number(source, f"poly[{i}]", a) for i, a in enumerate(value))
        elif key == "stretch_order":  # a word, checked by the model (omnidirectional)
            if not isinstance(value, str):
                raise InputError(source, f"field 'stretch_order' must be a word, got {value!r}")
            kwargs[key] = value
        else:
            kwargs[key] = _number(source, key, value)
    try:
        return cls(**kwargs)
    except InputError as err:
        raise InputError(source, err.problem) from None
