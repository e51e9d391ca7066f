# One shard of `servoscope experiment noise` per pod: an Indexed Job of 16 completions.
# Then: kubectl wait --for=condition=complete job/servoscope-noise && kubectl apply -f noise-merge.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: servoscope-noise
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: servoscope:latest
          resources:
            requests: { cpu: "4", memory: 2Gi }
          command: ["/bin/sh", "-c"]
          # The shard count (16) must equal `completions`; every pod uses the same settings.
          args:
            - >-
              mkdir -p /results/parts &&
              servoscope experiment noise --seeds 20 --sigmas 0,0.1,0.25,0.5,1,2
              --shard "${JOB_COMPLETION_INDEX}/16" --threads 4
              --json "/results/parts/noise-${JOB_COMPLETION_INDEX}.json" --quiet
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: servoscope-results }
