# Merges the 16 partial documents of job/servoscope-noise into /results/noise.json.
apiVersion: batch/v1
kind: Job
metadata:
  name: servoscope-noise-merge
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: servoscope:latest
          command: ["/bin/sh", "-c"]
          args:
            - servoscope experiment merge /results/parts/noise-*.json --json /results/noise.json
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: servoscope-results }
