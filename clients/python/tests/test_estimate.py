"""Client.estimate against the real server (pinhole model)."""

from datetime import datetime, timezone

import grpc
import numpy as np
import pytest

from dronedar_client import Client, DetectionStatus, DronedarError
from imaging import jpeg_bytes, png_bytes

BOXES = [[100.0, 120.0, 40.0, 20.0], [300.0, 200.0, 80.0, 44.0], [10.5, 400.25, 12.0, 9.0]]


def ranges(result):
    return [r.range_m for r in result]


def test_rgb_array_answers_every_box_in_order(client, frame_rgb):
    t = datetime(2026, 12, 15, 10, 0, 0, 250000, tzinfo=timezone.utc)
    result = client.estimate(frame_rgb, BOXES, camera_id="cam-a", frame_id=42, capture_time=t,
                             detection_ids=["a", "b", "c"], track_ids=["t1", "", "t3"])
    assert result.camera_id == "cam-a"
    assert result.frame_id == 42
    assert result.capture_time == t
    assert result.model_name == "dronedar-pinhole"
    assert result.error is None
    assert result.timings is not None and result.timings.total_us > 0
    assert [r.detection_id for r in result] == ["a", "b", "c"]
    assert [r.track_id for r in result] == ["t1", "", "t3"]
    for r in result:
        assert r.ok and r.status == DetectionStatus.OK and r.status_message == ""
        assert r.range_m > 0
        assert r.range_m == pytest.approx(r.range_ft * 0.3048, rel=1e-5)
        assert r.sigma_m is None  # the pinhole model has no uncertainty output
        assert r.filtered_range_m is None and r.range_rate_mps is None  # unary: no filter
    # The pinhole ranges by angular size: the larger box is nearer.
    assert result[1].range_m < result[0].range_m


def test_bgr_array_is_sent_raw_and_answered_like_rgb(client, frame_rgb):
    bgr = np.ascontiguousarray(frame_rgb[:, :, ::-1])
    rgb_result = client.estimate(frame_rgb, BOXES, camera_id="cam-a")
    bgr_result = client.estimate(bgr, BOXES, camera_id="cam-a", channels="bgr")
    assert ranges(bgr_result) == ranges(rgb_result)
    assert all(r.ok for r in bgr_result)


@pytest.mark.parametrize("encode", [png_bytes, jpeg_bytes], ids=["png", "jpeg"])
def test_encoded_bytes(client, frame_rgb, encode):
    data = encode(frame_rgb)
    from_bytes = client.estimate(data, BOXES, camera_id="cam-a", frame_id=7)
    from_array = client.estimate(frame_rgb, BOXES, camera_id="cam-a")
    assert from_bytes.frame_id == 7
    assert all(r.ok for r in from_bytes)
    # The pinhole model sees only the box and the frame size, which bytes carry too.
    assert ranges(from_bytes) == ranges(from_array)


def test_image_file_path(client, frame_rgb, tmp_path):
    path = tmp_path / "frame.png"
    path.write_bytes(png_bytes(frame_rgb))
    assert ranges(client.estimate(path, BOXES, camera_id="cam-a")) == \
        ranges(client.estimate(frame_rgb, BOXES, camera_id="cam-a"))


def test_crops_without_a_frame(client, frame_rgb):
    crops = []
    for i, (x, y, w, h) in enumerate(BOXES):
        crop = frame_rgb[int(y):int(y + h), int(x):int(x + w)]
        crops.append(png_bytes(np.ascontiguousarray(crop)) if i % 2 else crop)
    result = client.estimate(None, BOXES, camera_id="cam-a", crops=crops, frame_size=(640, 480))
    assert all(r.ok for r in result)
    assert ranges(result) == ranges(client.estimate(frame_rgb, BOXES, camera_id="cam-a"))


def test_crops_without_frame_size_is_refused_before_sending(client, frame_rgb):
    with pytest.raises(ValueError, match="frame_size"):
        client.estimate(None, BOXES[:1], camera_id="cam-a", crops=[frame_rgb[:10, :10]])


def test_xyxy_boxes_equal_their_xywh(client, frame_rgb):
    xyxy = np.array([[x, y, x + w, y + h] for x, y, w, h in BOXES], dtype=np.float32)
    a = client.estimate(frame_rgb, xyxy, camera_id="cam-a", box_format="xyxy")
    b = client.estimate(frame_rgb, np.array(BOXES), camera_id="cam-a")
    assert ranges(a) == ranges(b)


def test_bad_boxes_get_a_status_and_the_rest_is_answered(client, frame_rgb):
    boxes = [[100, 120, 40, 20], [10, 10, float("nan"), 5], [10, 10, 0, 5],
             [5000, 5000, 10, 10], [300, 200, 80, 44]]
    result = client.estimate(frame_rgb, boxes, camera_id="cam-a")
    assert [r.status for r in result] == [
        DetectionStatus.OK, DetectionStatus.INVALID_BOX, DetectionStatus.DEGENERATE_BOX,
        DetectionStatus.BOX_OUTSIDE_FRAME, DetectionStatus.OK]
    for r in result[1:4]:
        assert r.range_m is None and r.range_ft is None and r.status_message
    assert "width" in result[1].status_message


def test_no_boxes_is_an_empty_answer(client, frame_rgb):
    result = client.estimate(frame_rgb, [], camera_id="cam-a", frame_id=3)
    assert len(result) == 0 and result.frame_id == 3


def test_invalid_intrinsics_raise_with_the_code_and_message(client, frame_rgb):
    with pytest.raises(DronedarError) as info:
        client.estimate(frame_rgb, BOXES, camera_id="cam-a", intrinsics=(-1.0, 500.0, 320, 240))
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "intrinsics" in info.value.message
    assert str(info.value).startswith("INVALID_ARGUMENT: ")


def test_missing_crops_without_a_frame_is_invalid_argument(client, frame_rgb):
    with pytest.raises(DronedarError) as info:
        client.estimate(None, BOXES[:2], camera_id="cam-a", crops=[frame_rgb[:20, :40], None],
                        frame_size=(640, 480))
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.message


def test_undecodable_bytes_are_invalid_argument(client):
    with pytest.raises(DronedarError) as info:
        client.estimate(b"not an image", BOXES, camera_id="cam-a")
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT


def test_deadline_exceeded(client, frame_rgb):
    with pytest.raises(DronedarError) as info:
        client.estimate(frame_rgb, BOXES, camera_id="cam-a", timeout=1e-6)
    assert info.value.code == grpc.StatusCode.DEADLINE_EXCEEDED


def test_unreachable_server_is_unavailable_without_retry():
    """(With the default Retry the call waits for the server instead:
    test_retry.py.)"""
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with Client(f"127.0.0.1:{port}", timeout=5, retry=None) as c:
        with pytest.raises(DronedarError) as info:
            c.model_info()
    assert info.value.code == grpc.StatusCode.UNAVAILABLE


def test_spans_and_classes_size_the_answer(client, frame_rgb):
    """The pinhole's range is ∝ the span it assumes (0.3984 m, its prior):
    a request span wins, then the class table (class 0 is a class), then
    the prior; an unknown class falls back and says so."""
    box = BOXES[0]
    result = client.estimate(frame_rgb, [box] * 5, camera_id="cam-a",
                             spans_m=[0.7968, None, None, None, 0.01],
                             class_ids=[0, 0, 4, 9, None])
    base = client.estimate(frame_rgb, [box], camera_id="cam-a")[0]
    assert base.span_source == "MODEL" and base.span_m_used == pytest.approx(0.3984)
    r = list(result)
    assert r[0].span_source == "REQUEST"
    assert r[0].range_m == pytest.approx(2 * base.range_m, rel=1e-6)
    assert r[1].span_source == "CLASS" and r[1].span_m_used == pytest.approx(0.25)
    assert r[0].span_spread_used == 0 and base.span_spread_used == 0
    assert r[1].range_m == pytest.approx(base.range_m * 0.25 / 0.3984, rel=1e-6)
    assert r[2].span_source == "CLASS"
    assert r[1].span_spread_used == pytest.approx(0.2) and r[2].span_spread_used == 0
    assert r[2].range_m == pytest.approx(base.range_m * 1.6 / 0.3984, rel=1e-6)
    assert r[3].span_source == "MODEL" and "class_id 9" in r[3].span_message
    assert r[3].range_m == pytest.approx(base.range_m, rel=1e-6)
    assert r[4].status == DetectionStatus.INVALID_SPAN and "0.05..=50 m" in r[4].status_message
    info = client.model_info()
    assert info.accepts_span
    assert info.model_prior_span_m == pytest.approx(0.3984)
    assert info.prior_span_m == pytest.approx(0.3984)
    assert info.prior_span_spread == 0
    assert [(c.class_id, c.name) for c in info.classes] == [(0, "quad"), (4, "fixed-wing")]
    assert info.classes[0].span_spread == pytest.approx(0.2)
    # The pinhole declares no class ratios: no class's geometry is applied.
    assert all(c.class_ratio is None for c in info.classes)
    assert all(x.class_ratio_used is None for x in r[:4])

