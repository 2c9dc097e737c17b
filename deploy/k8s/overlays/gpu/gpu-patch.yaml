---
# JSON 6902 patch applied to the base Deployment.
- op: add
  path: /spec/template/spec/nodeSelector
  value:
    nvidia.com/gpu.present: "true"
- op: add
  path: /spec/template/spec/tolerations
  value:
    - key: nvidia.com/gpu
      operator: Exists
      effect: NoSchedule
- op: replace
  path: /spec/template/spec/containers/0/resources
  value:
    requests:
      cpu: "2"
      memory: 4Gi
      nvidia.com/gpu: 1
    limits:
      cpu: "4"
      memory: 8Gi
      nvidia.com/gpu: 1
- op: add
  path: /spec/template/spec/containers/0/env/-
  value:
    name: DRONEDAR_MODEL__EXECUTION_PROVIDER
    value: cuda
- op: add
  path: /spec/template/spec/containers/0/env/-
  value:
    name: DRONEDAR_BATCHING__MAX_BATCH_SIZE
    value: "64"
