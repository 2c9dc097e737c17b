"""examples/detector_pipeline.py runs against the server (Pillow or OpenCV reader)."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imaging import png_bytes

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "detector_pipeline.py"
LINE = re.compile(r"^frame_(\d{3})\.png: frame (\d+), \d+ ms: 0: +([0-9.]+) m \( *(\d+) ft\)")


@pytest.mark.parametrize("mode", [[], ["--stream"]], ids=["unary", "stream"])
def test_detector_pipeline_on_a_folder(pinhole_server, tmp_path, mode):
    rng = np.random.default_rng(5)
    for i in range(4):
        frame = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
        (tmp_path / f"frame_{i:03d}.png").write_bytes(png_bytes(frame))
    out = subprocess.run([sys.executable, str(EXAMPLE), "--server", pinhole_server.address,
                          *mode, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith(f"server {pinhole_server.address}: model dronedar-pinhole")
    matches = [LINE.match(line) for line in lines[1:]]
    assert all(matches) and len(matches) == 4, out.stdout
    assert [int(m.group(1)) for m in matches] == [0, 1, 2, 3]
    ranges = [float(m.group(3)) for m in matches]
    # The stub detector's box grows every frame: the pinhole range falls.
    assert ranges == sorted(ranges, reverse=True) and ranges[0] > ranges[-1]
    if mode:
        assert all("filtered" in line for line in lines[1:])


REPLAY = Path(__file__).resolve().parents[1] / "examples" / "replay_truth.py"


def test_replay_truth_reports_a_log_of_radar_and_remote_id_ranges(pinhole_server, tmp_path):
    from dronedar_client import Client

    sys.path.insert(0, str(REPLAY.parent))
    from replay_truth import slant_range_m

    # 1 km due north at the equator, 100 m up: 1004.99 m (flat-earth check).
    assert abs(slant_range_m((0.0, 0.0, 0.0), 1000.0 / 110574.3, 0.0, 100.0) - 1004.99) < 0.5
    frame = np.random.default_rng(9).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    t0 = 1_700_000_000.0
    with Client(pinhole_server.address, timeout=30) as c:
        for i in range(6):  # the recorded run: radar track "r1"
            c.estimate(frame, [[50.0, 60.0, 20.0 + i, 10.0]], camera_id="replay-a",
                       frame_id=i, capture_time=t0 + i, track_ids=["r1"])
    camera = (47.0, 8.0, 400.0)
    rows = ["camera_id,frame_id,detection_id,track_id,capture_time,range_m,lat,lon,alt_m,source"]
    # The pinhole answers these boxes at 5.5–6.8 m: truths about 1.2 × that.
    rows += [f"replay-a,,,r1,{t0 + i},{8.0 - 0.3 * i:.1f},,,,radar" for i in range(5)]
    rows.append("replay-a,5,0,,,,47.00005,8.0,404.0,remote-id")  # 5.6 m north, 4 m up
    rows.append("replay-a,99,0,,,8,,,,radar")  # no such answer
    rows.append("replay-a,1,0,,,,,,,radar")  # no truth at all
    log = tmp_path / "truths.csv"
    log.write_text("\n".join(rows) + "\n")
    out = subprocess.run([sys.executable, str(REPLAY), "--server", pinhole_server.address,
                          "--camera-position", ",".join(map(str, camera)), str(log)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out  # one bad row
    assert "truths.csv:9: neither range_m nor lat/lon/alt_m" in out.stderr
    assert "acks: ACCEPTED 6, NO_MATCH 1" in out.stdout, out.stdout
    assert "camera replay-a: 6 reports" in out.stdout and "applied" in out.stdout
    remote_id = slant_range_m(camera, 47.00005, 8.0, 404.0)
    assert 6.8 < remote_id < 6.9
    assert f"replay-a {remote_id:.1f} m: ACCEPTED" in out.stdout, out.stdout
