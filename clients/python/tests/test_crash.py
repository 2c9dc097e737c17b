"""A crash under load. While a blocking client, an asyncio client and a
stream send frames and a reporter has truth reports acknowledged, the server
is killed with SIGKILL and started again on the same port, as Kubernetes
restarts a container. With the client's default ``Retry`` both unary clients
come back by themselves (here without a failed call, unless the new process
is still loading its model when their retries run out: then only in the gap,
UNAVAILABLE); the stream fails once and
its caller opens a new one (what the README tells callers to do); every
report acknowledged before the kill is in the calibration state after it
(the periodic writer is held off for an hour, so only the acknowledgement's
own write can have kept them).

Run with ``-s`` to see each client's gap (last answer before the kill to
the first after it) and failures."""

from __future__ import annotations

import asyncio
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from conftest import PINHOLE_MODEL, Server
from dronedar_client import AsyncClient, Client, DronedarError

BOX = [[100.0, 120.0, 40.0, 20.0]]
# The pinhole restarts in a fraction of a second; DD_CRASH_MODEL (say the
# shipped default, with a release DD_CLIENT_SERVER_BIN) measures a restart
# that loads and warms a real model. Every call sends intrinsics, which
# the pinhole ignores and the default needs.
MODEL = Path(os.environ.get("DD_CRASH_MODEL", PINHOLE_MODEL))
K = (500.0, 500.0, 320.0, 240.0)
RUN_BEFORE_S = 2.0
RUN_AFTER_S = 3.0


@dataclass
class Seen:
    """What one client saw: when each call ended, and whether it was answered."""

    ends: list = field(default_factory=list)  # (time, ok, code name or "")

    def ok(self, t: float) -> None:
        self.ends.append((t, True, ""))

    def failed(self, t: float, e: DronedarError) -> None:
        self.ends.append((t, False, f"{e.code.name}: {e.message}"))

    def figures(self, killed: float, back: float) -> dict:
        oks = [t for t, ok, _ in self.ends if ok]
        before = [t for t in oks if t < killed]
        after = [t for t in oks if t >= killed]
        fails = [(t, c) for t, ok, c in self.ends if not ok]
        return {
            "answered": len(oks),
            "answered after": len(after),
            "gap_s": (after[0] - before[-1]) if before and after else None,
            "failed in the gap": sum(1 for t, _ in fails if killed <= t < back),
            "failed otherwise": sum(1 for t, _ in fails if not killed <= t < back),
            "codes": sorted({c for _, c in fails}),
        }


def _blocking(address: str, frame, stop: threading.Event, seen: Seen) -> None:
    with Client(address, timeout=30) as c:
        frame_id = 0
        while not stop.is_set():
            frame_id += 1
            try:
                c.estimate(frame, BOX, camera_id="crash-sync", frame_id=frame_id, intrinsics=K)
                seen.ok(time.monotonic())
            except DronedarError as e:
                seen.failed(time.monotonic(), e)


def _asyncio(address: str, frame, stop: threading.Event, seen: Seen) -> None:
    async def run():
        async with AsyncClient(address, timeout=30) as c:
            frame_id = 0
            while not stop.is_set():
                frame_id += 1
                try:
                    await c.estimate(frame, BOX, camera_id="crash-aio", frame_id=frame_id,
                                     intrinsics=K)
                    seen.ok(time.monotonic())
                except DronedarError as e:
                    seen.failed(time.monotonic(), e)
    asyncio.run(run())


def _stream(address: str, frame, stop: threading.Event, seen: Seen, reopened: list) -> None:
    # A stream is not retried by the channel: the caller waits for the
    # server and opens a new one (the README's loop). A request answered
    # UNAVAILABLE alone (the new process still loading its model) is sent
    # again after a pause.
    with Client(address, timeout=30) as c:
        while not stop.is_set():
            try:
                with c.stream("crash-stream", timeout=30) as s:
                    while not stop.is_set():
                        s.send(frame, BOX, intrinsics=K)
                        r = next(s)
                        if r.error is not None:
                            if r.error.code.name != "UNAVAILABLE":
                                raise AssertionError(f"a request failed alone: {r.error}")
                            seen.failed(time.monotonic(), r.error)
                            time.sleep(0.05)
                            continue
                        seen.ok(time.monotonic())
            except DronedarError as e:
                seen.failed(time.monotonic(), e)
                reopened.append(time.monotonic())
                try:
                    c.wait_until_serving(timeout=30)
                except DronedarError:
                    pass


def _reporter(address: str, frame, stop: threading.Event, acked: list, unsure: list) -> None:
    with Client(address, timeout=30) as c:
        frame_id = 0
        while not stop.is_set():
            frame_id += 1
            try:
                r = c.estimate(frame, BOX, camera_id="crash-truth", frame_id=frame_id,
                               intrinsics=K)[0]
                ack = c.report_truth("crash-truth", frame_id, r.detection_id,
                                     r.range_m * 0.8, 1.0, source="radar")
            except DronedarError as e:
                unsure.append(e.code.name)  # not acknowledged: nothing was promised
                continue
            if ack.accepted:
                acked.append(time.monotonic())
            else:
                # Taken by the old process, its answer lost in the kill and
                # the retry NO_MATCH on the new one: may be kept or not.
                unsure.append(ack.status)


@pytest.fixture()
def crash_server(tmp_path):
    state = tmp_path / "calibration.json"
    server = Server(MODEL, tmp_path, extra_config=f"""
[calibration]
state_file = "{state}"
state_write_interval_s = 3600.0
""")
    yield server
    server.stop()


def test_every_client_comes_back_after_a_sigkill_and_nothing_acknowledged_is_lost(
        crash_server, frame_rgb):
    address, frame = crash_server.address, frame_rgb
    stop = threading.Event()
    seen = {"blocking": Seen(), "asyncio": Seen(), "stream": Seen()}
    reopened: list = []
    acked: list = []
    unsure: list = []
    threads = [
        threading.Thread(target=_blocking, args=(address, frame, stop, seen["blocking"])),
        threading.Thread(target=_asyncio, args=(address, frame, stop, seen["asyncio"])),
        threading.Thread(target=_stream, args=(address, frame, stop, seen["stream"], reopened)),
        threading.Thread(target=_reporter, args=(address, frame, stop, acked, unsure)),
    ]
    for t in threads:
        t.start()
    try:
        time.sleep(RUN_BEFORE_S)
        killed = time.monotonic()
        crash_server.kill()
        acked_before_kill = sum(1 for t in acked if t < killed)
        crash_server.start_again()
        back = time.monotonic()
        time.sleep(RUN_AFTER_S)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a client did not stop"

    figures = {name: s.figures(killed, back) for name, s in seen.items()}
    print(f"\nserver down (kill to SERVING again): {back - killed:.3f} s")
    for name, f in figures.items():
        gap = "-" if f["gap_s"] is None else f"{f['gap_s']:.3f} s"
        print(f"{name}: answered {f['answered']} ({f['answered after']} after the restart), "
              f"gap {gap}, failed in the gap {f['failed in the gap']} {f['codes']}, "
              f"failed otherwise {f['failed otherwise']}")
    with Client(address, timeout=30) as c:
        cal = {x.camera_id: x for x in c.model_info().calibrations}
    kept = cal["crash-truth"].reports if "crash-truth" in cal else 0
    print(f"truth reports acknowledged before the kill: {acked_before_kill}, "
          f"in the state after the restart: {kept} (acknowledged in all: {len(acked)}; "
          f"not acknowledged: {unsure})")

    for name in ("blocking", "asyncio"):
        f = figures[name]
        # The retries cover the dropped connection and the server being
        # down; a restart whose model load outlasts the five attempts (a
        # slow machine, a big model) is answered UNAVAILABLE "still
        # loading" in the gap, never once the server is SERVING again.
        assert f["failed otherwise"] == 0, (name, f)
        assert all(c.startswith("UNAVAILABLE") for c in f["codes"]), (name, f)
        assert f["gap_s"] is not None and f["answered after"] > 0, (name, f)
    s = figures["stream"]
    assert s["answered after"] > 0 and s["gap_s"] is not None, s
    assert s["failed otherwise"] == 0, s
    assert reopened, "the stream never saw the kill"
    assert acked_before_kill > 0, "no report was acknowledged before the kill"
    # Every acknowledged report was written (those after the kill joined
    # answers of the new process); one taken but not acknowledged (the kill
    # fell between its write and its ack) may be there too.
    assert len(acked) <= kept <= len(acked) + len(unsure), (kept, len(acked), unsure)
