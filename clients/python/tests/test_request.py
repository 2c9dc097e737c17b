"""Request building, without a server."""

from datetime import datetime, timezone

import numpy as np
import pytest

from dronedar_client import Intrinsics, build_request
from dronedar_client.v1 import ranging_pb2 as pb


def test_raw_rgb_bgr_and_gray():
    frame = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    for channels, fmt in (("rgb", pb.PIXEL_FORMAT_RGB8), ("bgr", pb.PIXEL_FORMAT_BGR8)):
        req = build_request(frame, [[0, 0, 2, 2]], camera_id="c", channels=channels)
        assert req.WhichOneof("image") == "raw"
        assert (req.raw.width, req.raw.height, req.raw.format) == (5, 4, fmt)
        assert req.raw.data == frame.tobytes()
        assert (req.frame_width, req.frame_height) == (5, 4)
    gray = build_request(frame[:, :, 0], [], camera_id="c")
    assert gray.raw.format == pb.PIXEL_FORMAT_GRAY8 and len(gray.raw.data) == 20


def test_non_contiguous_views_are_packed():
    frame = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    view = frame[1:5, 2:7]
    req = build_request(view, [], camera_id="c")
    assert (req.raw.width, req.raw.height) == (5, 4)
    assert req.raw.data == np.ascontiguousarray(view).tobytes()


def test_encoded_bytes_pass_through():
    req = build_request(b"\x89PNG...", [[1, 2, 3, 4]], camera_id="c")
    assert req.WhichOneof("image") == "encoded" and req.encoded.data == b"\x89PNG..."
    assert (req.frame_width, req.frame_height) == (0, 0)


def test_xyxy_and_xywh():
    xyxy = build_request(b"x", np.array([[10, 20, 50, 45]]), camera_id="c", box_format="xyxy")
    d = xyxy.detections[0]
    assert (d.x_min, d.y_min, d.width, d.height) == (10, 20, 40, 25)
    xywh = build_request(b"x", [(10, 20, 40, 25)], camera_id="c")
    assert xywh.detections[0] == d
    single = build_request(b"x", [10, 20, 40, 25], camera_id="c")
    assert single.detections[0] == d


def test_torch_like_tensors_are_accepted():
    class FakeTensor:  # what ultralytics' Boxes.xyxy is, on any device
        def __init__(self, a):
            self.a = a

        def detach(self):
            return self

        def cpu(self):
            return self

        def numpy(self):
            return self.a

    req = build_request(b"x", FakeTensor(np.array([[1.0, 2.0, 4.0, 8.0]])), camera_id="c",
                        box_format="xyxy")
    assert (req.detections[0].width, req.detections[0].height) == (3, 6)


def test_ids_and_defaults():
    req = build_request(b"x", [[0, 0, 1, 1], [0, 0, 2, 2]], camera_id="c", frame_id=9,
                        track_ids=["t", None], confidences=np.array([0.5, 0.25]),
                        class_ids=[3, 4])
    assert [d.detection_id for d in req.detections] == ["0", "1"]
    assert [d.track_id for d in req.detections] == ["t", ""]
    assert [d.confidence for d in req.detections] == [0.5, 0.25]
    assert [d.class_id for d in req.detections] == [3, 4]
    assert req.frame_id == 9


def test_class_zero_and_spans_are_sent_and_none_is_left_absent():
    req = build_request(b"x", [[0, 0, 1, 1], [0, 0, 2, 2], [0, 0, 3, 3]], camera_id="c",
                        class_ids=[0, None, 7], spans_m=[None, 0.45, 1.5])
    d = req.detections
    # Class 0 (YOLO's first class) is on the wire; None is no class at all.
    assert [x.HasField("class_id") for x in d] == [True, False, True]
    assert (d[0].class_id, d[2].class_id) == (0, 7)
    assert [x.HasField("span_m") for x in d] == [False, True, True]
    assert d[1].span_m == pytest.approx(0.45)
    with pytest.raises(ValueError, match="spans_m has 1 entries for 3 boxes"):
        build_request(b"x", [[0, 0, 1, 1]] * 3, camera_id="c", spans_m=[0.3])


def test_capture_time():
    t = datetime(2026, 1, 2, 3, 4, 5, 600000, tzinfo=timezone.utc)
    a = build_request(b"x", [], camera_id="c", capture_time=t)
    b = build_request(b"x", [], camera_id="c", capture_time=t.timestamp())
    assert a.capture_time == b.capture_time
    assert a.capture_time.nanos == 600_000_000


def test_intrinsics_forms():
    k = Intrinsics.from_hfov(90.0, 640, 480)
    assert k.fx == pytest.approx(320.0) and k.fy == pytest.approx(320.0)
    assert (k.cx, k.cy) == (320.0, 240.0)
    forms = [k, {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}, (k.fx, k.fy, k.cx, k.cy)]
    msgs = [build_request(b"x", [], camera_id="c", intrinsics=f).intrinsics for f in forms]
    assert msgs[0] == msgs[1] == msgs[2]


@pytest.mark.parametrize("kwargs, match", [
    (dict(frame=b"x", boxes=[[1, 2, 3]]), "shape"),
    (dict(frame=b"x", boxes=[[1, 2, 3, 4]], box_format="cxcywh"), "box_format"),
    (dict(frame=np.zeros((4, 4, 3), np.float32), boxes=[]), "uint8"),
    (dict(frame=np.zeros((4, 4, 4), np.uint8), boxes=[]), "H×W×3"),
    (dict(frame=np.zeros((4, 4, 3), np.uint8), boxes=[], channels="rgba"), "channels"),
    (dict(frame=None, boxes=[[1, 2, 3, 4]]), "crops"),
    (dict(frame=b"x", boxes=[[1, 2, 3, 4]], track_ids=["a", "b"]), "track_ids"),
])
def test_bad_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_request(camera_id="c", **kwargs)


def test_bad_tls_type():
    from dronedar_client import Client

    with pytest.raises(TypeError):
        Client("127.0.0.1:1", tls="yes")
