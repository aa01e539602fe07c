# One ReadWriteMany volume for everything the pods share: JAX's compilation cache (kernels
# compile once per cluster, not once per actor) and the project folder (runs/, checkpoints).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: radium-shared
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
