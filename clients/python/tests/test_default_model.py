"""The shipped default model: focal length from the camera table or the request,
and pixels that arrive the same way whichever form they are sent in."""

import grpc
import numpy as np
import pytest

from dronedar_client import Client, DronedarError, Intrinsics
from imaging import png_bytes

BOX = [[100.0, 120.0, 40.0, 20.0]]


@pytest.fixture()
def dclient(default_server):
    with Client(default_server.address, timeout=60) as c:
        yield c


def test_needs_focal_length(dclient):
    info = dclient.model_info()
    assert info.needs_focal_length is True
    assert "mast" in info.camera_ids


def test_missing_focal_length_is_invalid_argument_naming_the_camera(dclient, frame_rgb):
    with pytest.raises(DronedarError) as info:
        dclient.estimate(frame_rgb, BOX, camera_id="cam-7")
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "cam-7" in info.value.message and "[cameras.cam-7]" in info.value.message


def test_camera_table_and_request_intrinsics(dclient, frame_rgb):
    from_table = dclient.estimate(frame_rgb, BOX, camera_id="mast")[0]
    same = dclient.estimate(frame_rgb, BOX, camera_id="cam-7",
                            intrinsics=Intrinsics.from_hfov(50.0, 640, 480))[0]
    assert from_table.ok and same.ok
    assert same.range_m == pytest.approx(from_table.range_m, rel=1e-6)
    assert from_table.sigma_m is not None and from_table.sigma_m > 0


def test_rgb_bgr_and_png_carry_the_same_pixels(dclient, frame_rgb):
    bgr = np.ascontiguousarray(frame_rgb[:, :, ::-1])
    rgb = dclient.estimate(frame_rgb, BOX, camera_id="mast")[0].range_m
    as_bgr = dclient.estimate(bgr, BOX, camera_id="mast", channels="bgr")[0].range_m
    as_png = dclient.estimate(png_bytes(frame_rgb), BOX, camera_id="mast")[0].range_m
    assert rgb == as_bgr == as_png
    # This model looks at the pixels: BGR pixels said to be RGB are another image.
    swapped = dclient.estimate(bgr, BOX, camera_id="mast", channels="rgb")[0].range_m
    assert swapped != rgb
