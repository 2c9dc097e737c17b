"""Replays a log of true ranges (radar tracks, Remote ID broadcasts, GPS
logs of test flights) as truth reports against a server that answered the
same detections, so each camera's answers are calibrated.

    python clients/python/examples/replay_truth.py --server localhost:50051 \\
        --token "$DRONEDAR_TOKEN" truths.csv

One row per truth. Columns: ``camera_id``; the answer, by ``frame_id`` and
``detection_id`` or by ``track_id`` and ``capture_time`` (Unix seconds or
ISO 8601, exactly as the detection's request sent it); the truth, either
``range_m`` (a radar's slant range) or ``lat``, ``lon``, ``alt_m`` (a Remote
ID or GPS position, WGS84, height above the ellipsoid) with the camera's
position given by ``--camera-position LAT,LON,ALT_M``; ``range_sigma_m``
(default ``--sigma-m``); ``source`` (default the file's name). The server
keeps answers for ``calibration.window_s`` (600 s by default): replay within
it. Prints each row's ack and, at the end, the acks by status and each
camera's calibration.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional, Tuple

from dronedar_client import Client

# WGS84 (NIMA TR8350.2): the ellipsoid Remote ID and GPS positions are on.
_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def ecef(lat_deg: float, lon_deg: float, alt_m: float) -> Tuple[float, float, float]:
    """Earth-centred Cartesian coordinates of a geodetic position, metres."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
    return ((n + alt_m) * math.cos(lat) * math.cos(lon),
            (n + alt_m) * math.cos(lat) * math.sin(lon),
            (n * (1.0 - _E2) + alt_m) * math.sin(lat))


def slant_range_m(camera: Tuple[float, float, float], lat: float, lon: float,
                  alt_m: float) -> float:
    """Straight-line distance from the camera's position to the target's."""
    return math.dist(ecef(*camera), ecef(lat, lon, alt_m))


def parse_time(text: str) -> Optional[float]:
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        t = datetime.fromisoformat(text)
        return (t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server", default="localhost:50051")
    ap.add_argument("--token", default=os.environ.get("DRONEDAR_TOKEN"),
                    help="a token of the server's calibration.report_tokens "
                         "(default $DRONEDAR_TOKEN; none: loopback only)")
    ap.add_argument("--camera-position", help="LAT,LON,ALT_M of the camera, for lat/lon rows")
    ap.add_argument("--sigma-m", type=float, default=5.0,
                    help="range_sigma_m of rows without one")
    ap.add_argument("csv", type=Path)
    args = ap.parse_args(argv)
    camera = None
    if args.camera_position:
        camera = tuple(float(v) for v in args.camera_position.split(","))
        if len(camera) != 3:
            ap.error("--camera-position wants LAT,LON,ALT_M")

    statuses: Counter = Counter()
    last = {}
    bad_rows = 0
    with Client(args.server, timeout=10) as client, open(args.csv, newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            try:
                if row.get("range_m"):
                    truth = float(row["range_m"])
                elif row.get("lat"):
                    if camera is None:
                        raise ValueError("a lat/lon row needs --camera-position")
                    truth = slant_range_m(camera, float(row["lat"]), float(row["lon"]),
                                          float(row["alt_m"]))
                else:
                    raise ValueError("neither range_m nor lat/lon/alt_m")
                ack = client.report_truth(
                    row["camera_id"], int(row.get("frame_id") or 0),
                    row.get("detection_id") or "", truth,
                    float(row.get("range_sigma_m") or args.sigma_m),
                    source=row.get("source") or args.csv.name,
                    track_id=row.get("track_id") or "",
                    capture_time=parse_time(row.get("capture_time") or ""),
                    token=args.token)
            except (KeyError, ValueError) as e:
                print(f"{args.csv}:{line}: {e}", file=sys.stderr)
                bad_rows += 1
                continue
            statuses[ack.status] += 1
            if ack.calibration is not None:
                last[row["camera_id"]] = ack.calibration
            print(f"{args.csv}:{line}: {row['camera_id']} {truth:.1f} m: {ack.status}"
                  + (f" ({ack.message})" if ack.message else ""))
    print("acks: " + ", ".join(f"{s} {n}" for s, n in sorted(statuses.items())))
    for cam, c in sorted(last.items()):
        print(f"camera {cam}: {c.reports} reports, factor {c.factor:.4f}"
              f" (σ of ln {c.log_sigma:.4f}), {'applied' if c.applied else 'not yet applied'}")
    return 1 if bad_rows else 0


if __name__ == "__main__":
    sys.exit(main())
