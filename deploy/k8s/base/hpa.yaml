---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dronedar
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: dronedar
  minReplicas: 2
  maxReplicas: 10
  metrics:
    # Not CPU: onnxruntime's intra-op threads spin while a session runs, so
    # a pod is at ~2.0 of its 2 cores with a single client (docs/OPERATIONS.md
    # "Sizing", CPU cores busy) and a CPU target would scale out on any load.
    # Admitted crops per pod is the load signal: at 16 in flight the shipped
    # model answered p50 40.5 ms / p99 64.0 ms at 393.6 crops/s on 2 cores, at
    # 64 p50 154.8 / p99 287.6 ms for no more throughput (make bench, sizing
    # block). Needs the gauge dronedar_in_flight_crops served through the
    # custom metrics API (prometheus-adapter or KEDA from the pods' /metrics).
    - type: Pods
      pods:
        metric:
          name: dronedar_in_flight_crops
        target:
          type: AverageValue
          averageValue: "16"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
