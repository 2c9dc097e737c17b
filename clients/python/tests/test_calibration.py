"""Field calibration through the client: truth reports for answered
detections calibrate the camera's later answers; bad reports are acks, not
exceptions; a reset forgets the camera. Its own camera ids, since the
session's server is shared."""

import asyncio

import pytest

from dronedar_client import AsyncClient, DronedarError

BOX = [[100.0, 120.0, 40.0, 20.0]]


def test_reports_calibrate_the_camera_and_a_reset_forgets_it(client, frame_rgb):
    first = client.estimate(frame_rgb, BOX, camera_id="calib-a", frame_id=0)[0]
    assert first.calibration_factor is None
    truth = first.range_m * 0.8
    for frame_id in range(5):  # the server's default min_reports
        r = client.estimate(frame_rgb, BOX, camera_id="calib-a", frame_id=frame_id)[0]
        ack = client.report_truth("calib-a", frame_id, r.detection_id, truth, 1.0, source="gps")
        assert ack.accepted, ack
        assert ack.log_ratio == pytest.approx(-0.2231, abs=1e-3)
    assert ack.calibration.applied and ack.calibration.reports == 5
    later = client.estimate(frame_rgb, BOX, camera_id="calib-a", frame_id=99)[0]
    assert later.calibration_factor == pytest.approx(0.8, rel=1e-4)
    assert later.range_m == pytest.approx(truth, rel=1e-4)
    info = client.model_info()
    assert any(c.camera_id == "calib-a" and c.applied for c in info.calibrations)
    # Another camera is not calibrated by them.
    other = client.estimate(frame_rgb, BOX, camera_id="calib-b", frame_id=99)[0]
    assert other.calibration_factor is None
    reset = client.reset_calibration("calib-a")
    assert not reset.applied and reset.reports == 0
    assert client.estimate(frame_rgb, BOX, camera_id="calib-a",
                           frame_id=100)[0].calibration_factor is None


def test_bad_reports_are_acks_and_long_ids_an_error(client, frame_rgb):
    client.estimate(frame_rgb, BOX, camera_id="calib-c", frame_id=1)
    assert client.report_truth("calib-c", 1, "nope", 50.0, 1.0).status == "NO_MATCH"
    assert client.report_truth("calib-c", 1, "0", float("nan"), 1.0).status == "INVALID"
    assert client.report_truth("calib-c", 1, "0", 50.0, 1.0).accepted
    assert client.report_truth("calib-c", 1, "0", 50.0, 1.0).status == "DUPLICATE"
    with pytest.raises(DronedarError) as e:
        client.report_truth("calib-c", 1, "0", 50.0, 1.0, source="x" * 300)
    assert e.value.code.name == "INVALID_ARGUMENT"


def test_the_async_client_reports_too(pinhole_server, frame_rgb):
    async def run():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            await c.estimate(frame_rgb, BOX, camera_id="calib-d", frame_id=3)
            ack = await c.report_truth("calib-d", 3, "0", 42.0, 1.0, source="radar")
            assert ack.accepted and ack.calibration.reports == 1
            assert (await c.reset_calibration("calib-d")).reports == 0
    asyncio.run(run())


def test_a_report_names_its_answer_by_track_and_capture_time(client, frame_rgb):
    t = 1_700_000_123.5
    r = client.estimate(frame_rgb, BOX, camera_id="calib-e", frame_id=7, capture_time=t,
                        track_ids=["radar-12"])[0]
    assert r.ok
    ack = client.report_truth("calib-e", 0, "", 42.0, 1.0, track_id="radar-12",
                              capture_time=t, source="radar")
    assert ack.accepted, ack
    assert client.report_truth("calib-e", 7, "0", 42.0, 1.0).status == "DUPLICATE"
