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
