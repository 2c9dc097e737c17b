"""The committed dronedar.v1 stubs are what grpcio-tools makes of proto/ now."""

import importlib.util
from pathlib import Path

from dronedar_client import DetectionStatus
from dronedar_client.v1 import ranging_pb2 as pb

CLIENT_ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location(
        "generate_stubs", CLIENT_ROOT / "tools" / "generate_stubs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_stubs_match_the_proto():
    gen = _generator()
    stale = gen.stale_files()
    assert stale == [], (f"stale generated stubs {stale} in {gen.PACKAGE_DIR}: run "
                         f"python clients/python/tools/generate_stubs.py")


def test_installed_stubs_are_the_committed_ones():
    gen = _generator()
    for name in gen.GENERATED:
        if name.endswith(".py"):
            installed = Path(pb.__file__).with_name(name).read_bytes()
            assert installed == (gen.PACKAGE_DIR / name).read_bytes(), name


def test_detection_status_mirrors_the_proto_enum():
    proto = {v.name.removeprefix("DETECTION_STATUS_"): v.number
             for v in pb.DESCRIPTOR.enum_types_by_name["DetectionStatus"].values}
    assert {s.name: s.value for s in DetectionStatus} == proto
