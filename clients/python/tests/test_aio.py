"""AsyncClient: the same API on grpc.aio."""

import asyncio

import grpc
import pytest

from dronedar_client import AsyncClient, DronedarError, HealthStatus


def run(coro):
    return asyncio.run(coro)


def test_async_estimate_health_model_info(pinhole_server, frame_rgb):
    async def main():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            assert await c.health() == HealthStatus.SERVING
            info = await c.model_info()
            result = await c.estimate(frame_rgb, [[100, 100, 40, 20], [1, 1, 60, 30]],
                                      camera_id="cam-x", frame_id=5)
            return info, result

    info, result = run(main())
    assert info.name == "dronedar-pinhole"
    assert result.frame_id == 5 and [r.ok for r in result] == [True, True]
    assert result[1].range_m < result[0].range_m


def test_async_stream_in_order(pinhole_server, frame_rgb):
    async def main():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            async with c.stream("cam-y") as s:
                sent = [await s.send(frame_rgb, [[100, 100, 20 + 3 * i, 10 + i]],
                                     track_ids=["t"], capture_time=100.0 + 0.05 * i)
                        for i in range(12)]
            got = [r async for r in s]
            return sent, got

    sent, got = run(main())
    assert [r.frame_id for r in got] == sent == list(range(1, 13))
    assert all(r[0].ok and r[0].filtered_range_m is not None for r in got)


def test_async_concurrent_unary_calls(pinhole_server, frame_rgb):
    async def main():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            return await asyncio.gather(*(
                c.estimate(frame_rgb, [[50, 50, 10 + i, 10 + i]], camera_id="cam-z", frame_id=i)
                for i in range(16)))

    results = run(main())
    assert [r.frame_id for r in results] == list(range(16))
    ranges_m = [r[0].range_m for r in results]
    assert ranges_m == sorted(ranges_m, reverse=True)  # bigger box, nearer


def test_async_error_carries_code(pinhole_server, frame_rgb):
    async def main():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            await c.estimate(frame_rgb, [[1, 1, 5, 5]], camera_id="cam-z",
                             intrinsics={"fx": float("inf"), "fy": 1.0, "cx": 0.0, "cy": 0.0})

    with pytest.raises(DronedarError) as info:
        run(main())
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT


def test_async_stream_request_error(pinhole_server, frame_rgb):
    async def main():
        async with AsyncClient(pinhole_server.address, timeout=30) as c:
            async with c.stream("cam-w") as s:
                await s.send(frame_rgb, [[1, 1, 5, 5]], intrinsics=(-1, -1, 0, 0))
                await s.send(frame_rgb, [[1, 1, 5, 5]])
            return [r async for r in s]

    bad, good = run(main())
    assert bad.error is not None and bad.error.code == grpc.StatusCode.INVALID_ARGUMENT
    assert good.error is None and good[0].ok
