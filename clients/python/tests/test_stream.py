"""Client.stream: results in send order, per-track filtering, per-request errors."""

import grpc
import numpy as np
import pytest

from dronedar_client import DronedarError


def test_results_come_back_in_send_order(client, frame_rgb):
    widths = [20.0 + 7 * ((i * 5) % 13) for i in range(24)]  # not monotone in time
    with client.stream("cam-s") as s:
        sent = [s.send(frame_rgb, [[100, 100, w, w / 2]]) for w in widths]
    results = list(s)
    assert sent == list(range(1, 25))
    assert [r.frame_id for r in results] == sent
    assert all(r.camera_id == "cam-s" and r.error is None for r in results)
    # Each answer is the one of its own request: the same as a unary call.
    for w, r in zip(widths, results):
        assert r[0].range_m == client.estimate(frame_rgb, [[100, 100, w, w / 2]],
                                               camera_id="cam-s")[0].range_m


def test_interleaved_send_and_receive(client, frame_rgb):
    with client.stream("cam-s") as s:
        for i in range(5):
            fid = s.send(frame_rgb, [[10, 10, 30, 20]], frame_id=1000 + i)
            assert next(s).frame_id == fid == 1000 + i
    assert list(s) == []


def test_tracked_detections_are_filtered(client, frame_rgb):
    with client.stream("cam-t") as s:
        for i in range(8):  # a drone approaching: the box grows
            w = 30.0 + 2 * i
            s.send(frame_rgb, [[100, 100, w, w / 2], [400, 300, 25, 12]],
                   track_ids=["drone-1", ""], capture_time=1_800_000_000.0 + 0.1 * i)
    results = list(s)
    assert len(results) == 8
    tracked = [r[0] for r in results]
    untracked = [r[1] for r in results]
    assert all(t.filtered_range_m is not None and t.range_rate_mps is not None
               for t in tracked)
    assert all(u.filtered_range_m is None and u.range_rate_mps is None for u in untracked)
    assert tracked[-1].range_rate_mps < 0  # approaching: the range shrinks
    assert tracked[-1].filtered_sigma_m is not None and tracked[-1].filtered_sigma_m > 0
    assert [t.track_update for t in tracked] == ["STARTED"] + ["UPDATED"] * 7
    assert all(u.track_update == "UNSPECIFIED" and u.track_message == "" for u in untracked)


def test_a_failed_request_does_not_end_the_stream(client, frame_rgb):
    with client.stream("cam-e") as s:
        s.send(frame_rgb, [[10, 10, 30, 20]])
        s.send(frame_rgb, [[10, 10, 30, 20]], intrinsics=(0.0, 0.0, 0.0, 0.0))
        s.send(frame_rgb, [[10, 10, 30, 20]])
    results = list(s)
    assert [r.frame_id for r in results] == [1, 2, 3]
    assert results[0].error is None and results[2].error is None and results[2][0].ok
    err = results[1].error
    assert isinstance(err, DronedarError)
    assert err.code == grpc.StatusCode.INVALID_ARGUMENT and "intrinsics" in err.message
    assert len(results[1]) == 0
    with pytest.raises(DronedarError):
        results[1].raise_for_error()


def test_send_after_close_is_refused(client, frame_rgb):
    s = client.stream("cam-c")
    s.close()
    with pytest.raises(RuntimeError):
        s.send(frame_rgb, [[10, 10, 30, 20]])
    assert list(s) == []


def test_stream_deadline_raises(client, frame_rgb):
    with pytest.raises(DronedarError) as info:
        with client.stream("cam-d", timeout=1e-6) as s:
            s.send(frame_rgb, [[10, 10, 30, 20]])
            next(s)
    assert info.value.code == grpc.StatusCode.DEADLINE_EXCEEDED


def test_boxes_as_numpy_float32_from_a_detector(client, frame_rgb):
    boxes = np.array([[100, 100, 140, 120], [300, 200, 380, 244]], dtype=np.float32)
    with client.stream("cam-n") as s:
        s.send(frame_rgb, boxes, box_format="xyxy", confidences=[0.9, 0.8], class_ids=[0, 0])
    (result,) = list(s)
    assert [r.ok for r in result] == [True, True]
