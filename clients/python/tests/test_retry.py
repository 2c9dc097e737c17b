"""The client's Retry settings: what they put on the channel, what they
refuse, and how a call to a server that is not there behaves with and
without them. (A real restart under load: test_crash.py.)"""

import json
import socket
import time

import pytest

from dronedar_client import Client, DronedarError, Retry
from dronedar_client._channel import DEFAULT_OPTIONS, channel_options


def test_the_default_retries_unary_calls_on_unavailable_and_leaves_streams_alone():
    opts = dict(channel_options(DEFAULT_OPTIONS, Retry()))
    assert opts["grpc.enable_retries"] == 1
    assert opts["grpc.max_reconnect_backoff_ms"] == 1000
    # A raw 640×480 frame (921,600 bytes) must fit what is kept for a retry.
    assert opts["grpc.per_rpc_retry_buffer_size"] >= 640 * 480 * 3
    (policy,) = json.loads(opts["grpc.service_config"])["methodConfig"]
    names = {(n["service"], n.get("method")) for n in policy["name"]}
    assert ("dronedar.v1.Ranging", "Estimate") in names
    assert ("dronedar.v1.Ranging", "ReportTruth") in names
    assert ("grpc.health.v1.Health", "Check") in names
    assert not any(m in (None, "EstimateStream") for s, m in names if s == "dronedar.v1.Ranging")
    assert policy["waitForReady"] is True
    assert policy["retryPolicy"]["retryableStatusCodes"] == ["UNAVAILABLE"]
    assert policy["retryPolicy"]["maxAttempts"] == 5
    assert policy["retryPolicy"]["initialBackoff"] == "0.05s"
    odd = dict(channel_options((), Retry(initial_backoff_s=0.1 * 3, max_backoff_s=1e-3)))
    odd_policy = json.loads(odd["grpc.service_config"])["methodConfig"][0]["retryPolicy"]
    assert odd_policy["initialBackoff"] == "0.3s" and odd_policy["maxBackoff"] == "0.001s"


def test_the_callers_own_options_win_and_none_turns_it_off():
    mine = (("grpc.max_reconnect_backoff_ms", 5000),)
    opts = channel_options(mine, Retry())
    assert [v for k, v in opts if k == "grpc.max_reconnect_backoff_ms"] == [5000]
    assert channel_options(mine, None) == list(mine)
    off = dict(channel_options((), Retry(max_attempts=1)))
    assert off["grpc.enable_retries"] == 0
    assert "retryPolicy" not in json.loads(off["grpc.service_config"])["methodConfig"][0]


@pytest.mark.parametrize("bad", [dict(max_attempts=0), dict(max_attempts=6),
                                 dict(initial_backoff_s=0), dict(initial_backoff_s=1e-5),
                                 dict(reconnect_max_s=-1.0),
                                 dict(multiplier=0.5), dict(buffer_bytes=-1)])
def test_bad_settings_are_refused_by_name(bad):
    with pytest.raises(ValueError) as e:
        Retry(**bad)
    assert next(iter(bad)) in str(e.value)


def _dead_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"  # closed again: nothing listens


def test_a_call_waits_for_a_server_that_is_down_until_its_deadline():
    address = _dead_address()
    with Client(address, timeout=0.5) as c:
        t = time.monotonic()
        with pytest.raises(DronedarError) as e:
            c.model_info()
        assert e.value.code.name == "DEADLINE_EXCEEDED"
        assert time.monotonic() - t >= 0.45
    with Client(address, timeout=5.0, retry=Retry(wait_for_ready=False, max_attempts=1)) as c:
        t = time.monotonic()
        with pytest.raises(DronedarError) as e:
            c.model_info()
        assert e.value.code.name == "UNAVAILABLE"
        assert time.monotonic() - t < 4.0
