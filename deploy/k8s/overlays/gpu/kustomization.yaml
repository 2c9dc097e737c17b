---
# GPU variant: the CUDA image, one GPU per pod, scheduled on GPU nodes.
#   kubectl apply -k deploy/k8s/overlays/gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
images:
  - name: dronedar
    newTag: cuda
patches:
  - path: gpu-patch.yaml
    target:
      kind: Deployment
      name: dronedar
