#!/usr/bin/env python3
"""A detector pipeline feeding DroneDAR: frames in, boxes from a detector, ranges out.

    python detector_pipeline.py --server localhost:50051 --hfov-deg 50 frames/    # a folder
    python detector_pipeline.py --server localhost:50051 --hfov-deg 50 clip.mp4   # a video
    python detector_pipeline.py ... --stream --camera-id north-mast               # tracker mode

Frames are read with OpenCV when it is installed (images and videos, BGR),
else with Pillow (image folders only, RGB). Replace ``detect`` with your
detector; a YOLO model from ultralytics, for instance::

    from ultralytics import YOLO
    model = YOLO("drone.pt")

    def detect(frame, channels):
        r = model(frame if channels == "bgr" else frame[:, :, ::-1], verbose=False)[0]
        return r.boxes.xyxy, r.boxes.conf.tolist(), [str(int(i)) for i in r.boxes.id or []]

The shipped default model needs the camera's focal length: pass --hfov-deg
(or --fx), or give the camera an entry in the server's camera table.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Iterator, List, Optional, Sequence, Tuple

import numpy as np

from dronedar_client import Client, DronedarError, Intrinsics

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff"}

try:
    import cv2  # type: ignore
except ImportError:  # Pillow fallback: image folders only
    cv2 = None


def read_frames(source: Path) -> Iterator[Tuple[str, np.ndarray, str]]:
    """(name, H×W×3 uint8 frame, "bgr" | "rgb") for each frame of a folder or video."""
    if source.is_dir():
        paths = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not paths:
            sys.exit(f"no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in {source}")
        for path in paths:
            if cv2 is not None:
                frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if frame is None:
                    print(f"{path.name}: unreadable, skipped", file=sys.stderr)
                    continue
                yield path.name, frame, "bgr"
            else:
                from PIL import Image

                with Image.open(path) as im:
                    yield path.name, np.asarray(im.convert("RGB")), "rgb"
        return
    if cv2 is None:
        sys.exit(f"{source}: reading videos needs OpenCV (pip install opencv-python-headless)")
    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        sys.exit(f"{source}: OpenCV cannot open it")
    index = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield f"{source.name}#{index}", frame, "bgr"
            index += 1
    finally:
        cap.release()


def detect(frame: np.ndarray, channels: str) -> Tuple[np.ndarray, List[float], List[str]]:
    """STUB DETECTOR: replace with your model.

    Returns (boxes as an (N, 4) xyxy array in frame pixels, confidences,
    track ids or [] when the detector does not track). This stub "detects"
    one drone-sized box in the middle of the frame, growing from frame to
    frame as if the drone approached, so the pipeline has something to range.
    """
    h, w = frame.shape[:2]
    detect.calls = getattr(detect, "calls", 0) + 1
    bw = max(4.0, w * (0.02 + 0.002 * detect.calls))
    bh = bw * 0.55
    cx, cy = w / 2, h / 2
    boxes = np.array([[cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2]], dtype=np.float32)
    return boxes, [0.9], ["stub-1"]


def intrinsics_for(frame: np.ndarray, args: argparse.Namespace) -> Optional[Intrinsics]:
    h, w = frame.shape[:2]
    if args.fx is not None:
        return Intrinsics(fx=args.fx, fy=args.fx, cx=w / 2, cy=h / 2)
    if args.hfov_deg is not None:
        return Intrinsics.from_hfov(args.hfov_deg, w, h)
    return None


def describe(name: str, result, elapsed_ms: float) -> str:
    if result.error is not None:
        return f"{name}: frame {result.frame_id} failed: {result.error}"
    parts = []
    for r in result:
        if not r.ok:
            parts.append(f"{r.detection_id}: {r.status.name} ({r.status_message})")
            continue
        s = f"{r.detection_id}: {r.range_m:7.1f} m ({r.range_ft:6.0f} ft)"
        if r.sigma_m is not None:
            s += f" ±{r.sigma_m:.1f} m"
        if r.filtered_range_m is not None:
            s += f", filtered {r.filtered_range_m:.1f} m, rate {r.range_rate_mps:+.1f} m/s"
        parts.append(s)
    return f"{name}: frame {result.frame_id}, {elapsed_ms:.0f} ms: " + ("; ".join(parts) or "no boxes")


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", type=Path, help="a folder of images or a video file")
    ap.add_argument("--server", default="localhost:50051")
    ap.add_argument("--camera-id", default="cam0")
    ap.add_argument("--hfov-deg", type=float, help="camera horizontal field of view, degrees")
    ap.add_argument("--fx", type=float, help="focal length in pixels (instead of --hfov-deg)")
    ap.add_argument("--stream", action="store_true",
                    help="one EstimateStream (track-filtered ranges) instead of unary calls")
    ap.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: all)")
    ap.add_argument("--timeout", type=float, default=10.0, help="per-call deadline, seconds")
    args = ap.parse_args(argv)

    with Client(args.server, timeout=args.timeout) as client:
        try:
            client.wait_until_serving(timeout=args.timeout)
            info = client.model_info()
        except DronedarError as e:
            print(f"{args.server}: {e}", file=sys.stderr)
            return 1
        print(f"server {args.server}: model {info.name} {info.version} ({info.architecture}, "
              f"{info.execution_provider}), needs focal length: {info.needs_focal_length}")
        if (info.needs_focal_length and args.hfov_deg is None and args.fx is None
                and args.camera_id not in info.camera_ids):
            print(f"the model needs a focal length: pass --hfov-deg or --fx, or use a camera id "
                  f"of the server's camera table {list(info.camera_ids)}", file=sys.stderr)
            return 2

        frames = read_frames(args.source)
        if args.max_frames:
            frames = (f for _, f in zip(range(args.max_frames), frames))
        failures = 0
        if args.stream:
            with client.stream(args.camera_id) as s:
                for name, frame, channels in frames:
                    boxes, conf, tracks = detect(frame, channels)
                    t0 = time.perf_counter()
                    s.send(frame, boxes, box_format="xyxy", channels=channels,
                           confidences=conf, track_ids=tracks or None, capture_time=time.time(),
                           intrinsics=intrinsics_for(frame, args))
                    result = next(s)  # answers come in send order
                    failures += result.error is not None
                    print(describe(name, result, 1e3 * (time.perf_counter() - t0)))
        else:
            for index, (name, frame, channels) in enumerate(frames):
                boxes, conf, tracks = detect(frame, channels)
                t0 = time.perf_counter()
                try:
                    result = client.estimate(frame, boxes, camera_id=args.camera_id,
                                             frame_id=index, box_format="xyxy",
                                             channels=channels, confidences=conf,
                                             track_ids=tracks or None,
                                             intrinsics=intrinsics_for(frame, args))
                except DronedarError as e:
                    failures += 1
                    print(f"{name}: {e}", file=sys.stderr)
                    continue
                print(describe(name, result, 1e3 * (time.perf_counter() - t0)))
        return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
