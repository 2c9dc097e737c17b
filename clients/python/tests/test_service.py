"""health() and model_info()."""

import grpc
import pytest

from dronedar_client import DronedarError, HealthStatus


@pytest.mark.parametrize("service", ["", "dronedar.v1.Ranging"])
def test_health_serving(client, service):
    assert client.health(service) == HealthStatus.SERVING


def test_health_of_an_unknown_service_raises_not_found(client):
    with pytest.raises(DronedarError) as info:
        client.health("no.such.Service")
    assert info.value.code == grpc.StatusCode.NOT_FOUND


def test_model_info(client):
    info = client.model_info()
    assert info.name == "dronedar-pinhole"
    assert info.architecture == "pinhole"
    assert info.box_features == "wh_area_aspect"
    assert info.box_feature_dim == 4
    assert info.output_unit == "ft"
    assert info.needs_focal_length is False
    assert info.has_uncertainty is False
    assert info.execution_provider == "cpu"
    assert info.max_batch_size >= 1 and info.input_size > 0
    assert tuple(info.camera_ids) == ("mast",)  # conftest's camera table
    summary = info.training_summary_json
    assert summary["hfov_deg"] == 50.0
