"""Calibration loaders (C3VD text, EndoMapper XML, OpenCV/ORB-SLAM3 YAML) and the project's
camera YAML / dict round trips and errors."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from prism.core.cameras import (
    KannalaBrandt,
    Omnidirectional,
    PinholeRadTan,
    camera_from_dict,
    load_c3vd_calibration,
    load_camera_yaml,
    load_endomapper_xml,
    load_opencv_fisheye_yaml,
    save_camera_yaml,
)
from prism.datasets.c3vd import C3VD_CAMERA
from prism.datasets.hyperkvasir import hyperkvasir_default_camera
from prism.core.errors import InputError


def _shared_data() -> Path:
    env = os.environ.get("PRISM_SHARED_DATA")
    return Path(env) if env else Path(__file__).parents[3] / ".." / "shared" / "data"


def _real(relative: str) -> Path:
    path = _shared_data() / relative
    if not path.is_file():
        pytest.skip(f"real sample {relative} not available (set PRISM_SHARED_DATA)")
    return path


C3VD_VALUES = ("1350 1080 679.544839263292 543.975887548343 769.243600037458 -0.000812770624150226 "
               "6.25674244578925e-07 -1.19662182144280e-09 0.999986882249990 0.00288273829525059 "
               "-0.00296316513429569")

CAMERAS = [
    hyperkvasir_default_camera(288),
    PinholeRadTan(640, 480, 520.0, 515.0, 322.5, 241.0, k1=-0.28, k2=0.07, p1=1.2e-3, p2=-8e-4, k3=-0.004),
    KannalaBrandt(1440, 1080, 726.7941, 727.7907, 742.7416, 542.1428, -0.1289632, -0.006051189, 0.001660961,
                  -7.847858e-05),
    C3VD_CAMERA,
]


def _assert_same_camera(a, b, atol):
    """Same model and size, every parameter within atol."""
    da, db = a.to_dict(), b.to_dict()
    assert (da["model"], da["width"], da["height"]) == (db["model"], db["width"], db["height"])
    assert da.keys() == db.keys()
    for key in da.keys() - {"model", "width", "height"}:
        if isinstance(da[key], str):  # stretch_order
            assert da[key] == db[key], key
        else:
            np.testing.assert_allclose(da[key], db[key], rtol=0, atol=atol, err_msg=key)


# ---------------------------------------------------------------------------- C3VD
def test_real_c3vd_calibration_file_loads_into_the_official_constants():
    cam = load_c3vd_calibration(_real("c3vd/calibration/cfhq190l_omnidirectional_values.txt"))
    _assert_same_camera(cam, C3VD_CAMERA, atol=1e-9)


def test_c3vd_file_is_converted_from_1_based_centre_and_efg_stretch(tmp_path):
    path = tmp_path / "calib_values.txt"
    path.write_text("width height cx cy a0 a2 a3 a4 e f g\n" + C3VD_VALUES + "\n")
    cam = load_c3vd_calibration(path)
    assert cam.cx == pytest.approx(679.544839263292 - 1, abs=1e-12)
    assert cam.cy == pytest.approx(543.975887548343 - 1, abs=1e-12)
    assert cam.poly[1] == 0.0 and cam.poly[2] == -0.000812770624150226
    assert (cam.c, cam.d, cam.e) == (0.999986882249990, 0.00288273829525059, -0.00296316513429569)


def test_c3vd_file_with_a_wrong_header_or_count_is_rejected(tmp_path):
    bad_header = tmp_path / "a_values.txt"
    bad_header.write_text("width height cy cx a0 a2 a3 a4 e f g\n" + C3VD_VALUES)
    with pytest.raises(InputError, match="header"):
        load_c3vd_calibration(bad_header)
    sibling = tmp_path / "b_values.txt"
    sibling.write_text(C3VD_VALUES)
    (tmp_path / "b_format.txt").write_text("Width height xc yc a0 a2 a3 a4 c d e\n")
    with pytest.raises(InputError, match="b_format.txt"):
        load_c3vd_calibration(sibling)
    short = tmp_path / "c.txt"
    short.write_text(" ".join(C3VD_VALUES.split()[:10]))
    with pytest.raises(InputError, match="11 numbers"):
        load_c3vd_calibration(short)
    outside = tmp_path / "d.txt"
    outside.write_text(C3VD_VALUES.replace("679.544839263292", "1679.5", 1))
    with pytest.raises(InputError, match="outside"):
        load_c3vd_calibration(outside)


# ---------------------------------------------------------------------------- EndoMapper
def test_real_endomapper_orbslam3_yaml_loads_endoscope_03():
    cam = load_opencv_fisheye_yaml(_real("endomapper/Endomapper_endoscope_03_full_video.yaml"))
    expected = KannalaBrandt(1440, 1080, 726.7941, 727.7907, 742.7416, 542.1428,
                             -0.1289632, -0.006051189, 0.001660961, -7.847858e-05)
    assert cam == expected


def test_real_nrslam_yaml_loads_with_the_size_given_and_0_based_k_names():
    path = _real("endomapper/kannala-brandt-settings.yaml")
    cam = load_opencv_fisheye_yaml(path, width=720, height=540)
    assert cam == KannalaBrandt(720, 540, 358.6052, 358.7408, 367.6783, 276.3991,
                                -0.1389272, -0.001239606, 0.0009125824, -4.071615e-05)
    with pytest.raises(InputError, match="Camera.width"):
        load_opencv_fisheye_yaml(path)


def test_opencv_matrix_yaml_written_by_cv2_filestorage_loads(tmp_path):
    path = str(tmp_path / "fisheye.yaml")
    K = np.array([[300.0, 0, 320.5], [0, 301.0, 240.25], [0, 0, 1]])
    D = np.array([[0.01], [-0.002], [3e-4], [-1e-5]])
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("K", K)
    fs.write("D", D)
    fs.release()
    cam = load_opencv_fisheye_yaml(path)
    assert cam == KannalaBrandt(640, 480, 300.0, 301.0, 320.5, 240.25, 0.01, -0.002, 3e-4, -1e-5)
    with pytest.raises(InputError, match="image_width"):
        load_opencv_fisheye_yaml(path, width=1280)


def test_opencv_yaml_of_another_model_or_missing_field_is_rejected(tmp_path):
    pinhole = tmp_path / "pinhole.yaml"
    pinhole.write_text('%YAML:1.0\nCamera.type: "PinHole"\nCamera1.fx: 1.0\n')
    with pytest.raises(InputError, match="Camera.type"):
        load_opencv_fisheye_yaml(pinhole)
    missing = tmp_path / "missing.yaml"
    missing.write_text("%YAML:1.0\nCamera1.fx: 700.0\nCamera1.fy: 700.0\nCamera1.cx: 700.0\nCamera1.cy: 500.0\n"
                       "Camera1.k1: 0.1\nCamera1.k2: 0.0\nCamera1.k3: 0.0\nCamera.width: 1440\nCamera.height: 1080\n")
    with pytest.raises(InputError, match="Camera1.k4"):
        load_opencv_fisheye_yaml(missing)


CALIBU_XML = """<?xml version="1.0" encoding="UTF-8"?>
<rig>
    <camera>
        <camera_model name="" index="0" serialno="-1" type="{type}" version="8">
            <width> 1440 </width>
            <height> 1080 </height>
            <right> [ 1; 0; 0 ] </right>
            <down> [ 0; 1; 0 ] </down>
            <forward> [ 0; 0; 1 ] </forward>
            <params> {params} </params>
        </camera_model>
        <pose>
            <T_wc> [ 1, 0, 0, 0; 0, 1, 0, 0; 0, 0, 1, 0 ] </T_wc>
        </pose>
    </camera>
</rig>
"""
PARAMS = "[ 726.7941; 727.7907; 742.7416; 542.1428; -0.1289632; -0.006051189; 0.001660961; -7.847858e-05 ]"


def test_endomapper_geometrical_xml_loads_kannala_brandt(tmp_path):
    path = tmp_path / "Endoscope_03_geometrical.xml"
    path.write_text(CALIBU_XML.format(type="calibu_fu_fv_u0_v0_kb4", params=PARAMS))
    cam = load_endomapper_xml(path)
    assert cam == KannalaBrandt(1440, 1080, 726.7941, 727.7907, 742.7416, 542.1428,
                                -0.1289632, -0.006051189, 0.001660961, -7.847858e-05)


@pytest.mark.parametrize("kind, params, match", [
    ("calibu_fu_fv_u0_v0_k1_k2", PARAMS, "kb4"),
    ("calibu_fu_fv_u0_v0_kb4", "[ 726.7; 727.7; 742.7 ]", "params"),
    ("calibu_fu_fv_u0_v0_kb4", "[ a; b; c; d; e; f; g; h ]", "numbers"),
])
def test_endomapper_xml_of_another_type_or_bad_params_is_rejected(tmp_path, kind, params, match):
    path = tmp_path / "cam.xml"
    path.write_text(CALIBU_XML.format(type=kind, params=params))
    with pytest.raises(InputError, match=match) as err:
        load_endomapper_xml(path)
    assert str(path) in str(err.value)


def test_endomapper_xml_with_another_axis_convention_is_rejected(tmp_path):
    path = tmp_path / "cam.xml"
    path.write_text(CALIBU_XML.format(type="calibu_fu_fv_u0_v0_kb4", params=PARAMS)
                    .replace("<down> [ 0; 1; 0 ]", "<down> [ 0; -1; 0 ]"))
    with pytest.raises(InputError, match="down"):
        load_endomapper_xml(path)


# ---------------------------------------------------------------------------- project YAML / dicts
@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: type(c).__name__)
def test_camera_yaml_round_trip_is_exact(tmp_path, cam):
    path = save_camera_yaml(cam, tmp_path / "camera.yaml")
    assert load_camera_yaml(path) == cam


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: type(c).__name__)
def test_to_dict_is_json_able_and_rebuilds_the_camera(cam):
    d = json.loads(json.dumps(cam.to_dict()))
    assert d["model"] == type(cam).MODEL
    assert camera_from_dict(d) == cam


def test_camera_yaml_reads_the_module_docstring_examples(tmp_path):
    from prism.core.cameras import loaders

    doc = loaders.__doc__
    section = doc.split("Examples, one per model:")[1].split("Numbers may be written")[0]
    blocks = [textwrap.dedent(block) for block in section.split("\n\n") if block.strip()]
    models = []
    for i, block in enumerate(blocks):
        path = tmp_path / f"example{i}.yaml"
        path.write_text(block)
        models.append(type(load_camera_yaml(path)))
    assert models == [PinholeRadTan, KannalaBrandt, Omnidirectional]


def test_plain_pinhole_yaml_needs_no_distortion_and_reads_1e_notation(tmp_path):
    path = tmp_path / "cam.yaml"
    path.write_text("model: pinhole\nwidth: 288\nheight: 288\nfx: 185\nfy: 184.36\ncx: 138.94\ncy: 152.59\n"
                    "k1: 1e-5\n")
    cam = load_camera_yaml(path)
    assert cam.k1 == 1e-5 and cam.k2 == 0.0 and cam.fx == 185.0


@pytest.mark.parametrize("text, field", [
    ("model: fisheye\nwidth: 10\nheight: 10\n", "model"),
    ("width: 10\nheight: 10\nfx: 1\n", "model"),
    ("model: pinhole\nwidth: 10\nheight: 10\nfy: 1.0\ncx: 1.0\ncy: 1.0\n", "fx"),
    ("model: pinhole\nwidth: 10\nheight: 10\nfx: 1.0\nfy: 1.0\ncx: 1.0\ncy: 1.0\nk4: 0.1\n", "k4"),
    ("model: pinhole\nwidth: 10\nheight: 10\nfx: one\nfy: 1.0\ncx: 1.0\ncy: 1.0\n", "fx"),
    ("model: pinhole\nwidth: 10.5\nheight: 10\nfx: 1.0\nfy: 1.0\ncx: 1.0\ncy: 1.0\n", "width"),
    ("model: pinhole\nwidth: 10\nheight: 10\nfx: -1.0\nfy: 1.0\ncx: 1.0\ncy: 1.0\n", "fx"),
    ("model: kannala_brandt\nwidth: 10\nheight: 10\nfx: 1\nfy: 1\ncx: 1\ncy: 1\nk1: 0\nk2: 0\nk3: 0\n", "k4"),
    ("model: omnidirectional\nwidth: 10\nheight: 10\ncx: 1\ncy: 1\npoly: 769.0\n", "poly"),
    ("model: omnidirectional\nwidth: 10\nheight: 10\ncx: 1\ncy: 1\n", "poly"),
    ("- just\n- a list\n", "mapping"),
    ("model: [unclosed\n", "YAML"),
])
def test_bad_camera_yaml_names_the_file_and_the_field(tmp_path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        load_camera_yaml(path)
    assert err.value.source == str(path)
    assert field in err.value.problem


def test_missing_camera_yaml_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_camera_yaml(tmp_path / "nope.yaml")
