#!/usr/bin/env python3
"""Regenerates the committed ``dronedar.v1`` stubs from ``proto/``.

    python clients/python/tools/generate_stubs.py            # rewrite the stubs
    python clients/python/tools/generate_stubs.py --check    # exit 1 if stale

Needs grpcio-tools (the version pinned in scripts/python-client-tests.sh, so
the output is byte-for-byte reproducible). protoc's Python output imports its
own package absolutely (``from dronedar.v1 import ranging_pb2``); the package
ships the stubs as ``dronedar_client.v1``, so that one import is rewritten to
a relative one. The test ``tests/test_stubs.py`` runs ``generate`` into a
temporary directory and compares.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
CLIENT_ROOT = HERE.parent
REPO_ROOT = CLIENT_ROOT.parent.parent
PROTO_ROOT = REPO_ROOT / "proto"
PROTO_FILE = "dronedar/v1/ranging.proto"
PACKAGE_DIR = CLIENT_ROOT / "src" / "dronedar_client" / "v1"
GENERATED = ("ranging_pb2.py", "ranging_pb2.pyi", "ranging_pb2_grpc.py")

_ABSOLUTE_IMPORT = "from dronedar.v1 import ranging_pb2 as"
_RELATIVE_IMPORT = "from . import ranging_pb2 as"


def generate(out_dir: Path, proto_root: Path = PROTO_ROOT) -> list[Path]:
    """Runs protoc (from grpcio-tools) and writes the three stub files to out_dir."""
    import grpc_tools
    from grpc_tools import protoc

    well_known = Path(grpc_tools.__file__).resolve().parent / "_proto"
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "grpc_tools.protoc",
            f"-I{proto_root}",
            f"-I{well_known}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(proto_root / PROTO_FILE),
        ]
        rc = protoc.main(args)
        if rc != 0:
            raise RuntimeError(f"protoc failed with exit status {rc}: {' '.join(args)}")
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []
        for name in GENERATED:
            text = (Path(tmp) / "dronedar" / "v1" / name).read_text(encoding="utf-8")
            if name == "ranging_pb2_grpc.py":
                if _ABSOLUTE_IMPORT not in text:
                    raise RuntimeError(f"{name}: expected {_ABSOLUTE_IMPORT!r} in protoc's output")
                text = text.replace(_ABSOLUTE_IMPORT, _RELATIVE_IMPORT)
            target = out_dir / name
            target.write_text(text, encoding="utf-8")
            written.append(target)
        return written


def stale_files(package_dir: Path = PACKAGE_DIR) -> list[str]:
    """Names of committed stub files that differ from freshly generated ones."""
    with tempfile.TemporaryDirectory() as tmp:
        generate(Path(tmp))
        return [
            name
            for name in GENERATED
            if not (package_dir / name).is_file()
            or not filecmp.cmp(Path(tmp) / name, package_dir / name, shallow=False)
        ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale stubs")
    args = parser.parse_args()
    if args.check:
        stale = stale_files()
        if stale:
            print(f"stale stubs in {PACKAGE_DIR}: {', '.join(stale)}; run {sys.argv[0]}")
            return 1
        print("stubs are up to date")
        return 0
    for path in generate(PACKAGE_DIR):
        print(f"wrote {os.path.relpath(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
