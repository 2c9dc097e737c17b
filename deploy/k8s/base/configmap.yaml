---
apiVersion: v1
kind: ConfigMap
metadata:
  name: dronedar-config
data:
  # Mounted over the image's /etc/dronedar/server.toml. Keys: docs/OPERATIONS.md.
  server.toml: |
    [server]
    listen = "0.0.0.0:50051"
    metrics_listen = "0.0.0.0:9090"
    drain_timeout_s = 25

    [model]
    path = "/opt/dronedar/models/dronedar-default.onnx"
    execution_provider = "cpu"
    instances = 1
    intra_threads = 2

    [batching]
    max_batch_size = 16
    max_queue_delay_us = 0
    # ≈ 1.3 s of the shipped model's saturated 391 crops/s on 2 cores
    # (make bench): a crop admitted behind more would wait past any
    # tracker's deadline, so it is shed (RESOURCE_EXHAUSTED) at once instead.
    max_in_flight_crops = 512

    [log]
    format = "json"
    filter = "info"
