# A Ray cluster for RADIUM runs (KubeRay operator, ray.io/v1). The head runs the coordinator
# (the driver of a RayJob) and no actors (num-cpus 0); each worker pod offers its CPUs to chain
# actors, one CPU per actor. With chains_per_actor=auto a population of n chains gets
# min(n, cluster CPUs) actors, so 2 x 10 chains fill 10 CPUs (the populations take turns).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: radium
spec:
  rayVersion: "2.61.0"
  headGroupSpec:
    rayStartParams:
      num-cpus: "0"
    template:
      spec:
        containers:
          - name: ray-head
            image: radium-pipeline:0.1.0
            resources:
              requests: {cpu: "2", memory: 4Gi}
              limits: {cpu: "2", memory: 4Gi}
            env: &radium-env
              - {name: RADIUM_PROJECT_DIR, value: /shared/project}
              - {name: RADIUM_JAX_CACHE_DIR, value: /shared/jax-cache}
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 10001, name: client}
            volumeMounts:
              - {name: shared, mountPath: /shared}
        volumes:
          - name: shared
            persistentVolumeClaim: {claimName: radium-shared}
  workerGroupSpecs:
    - groupName: chains
      replicas: 3
      minReplicas: 1
      maxReplicas: 8
      rayStartParams:
        num-cpus: "4"
      template:
        spec:
          containers:
            - name: ray-worker
              image: radium-pipeline:0.1.0
              resources:
                # about 0.5 GB per chain actor for the power tasks (benchmarks/results)
                requests: {cpu: "4", memory: 4Gi}
                limits: {cpu: "4", memory: 4Gi}
              env: *radium-env
              volumeMounts:
                - {name: shared, mountPath: /shared}
          volumes:
            - name: shared
              persistentVolumeClaim: {claimName: radium-shared}
