# The learner, a client of valex-router. Its run folder is on a volume, so a restarted pod
# continues the run: the command resumes when a checkpoint exists. RUN and CONFIG are set here;
# ACTORS must equal the number of actors in actors.yaml (each batch waits for that many actors);
# TRAIN_ARGS adds `valex-learner train` flags (e.g. --total-steps 4096).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: valex-runs
spec:
  accessModes: [ReadWriteOnce]
  resources: { requests: { storage: 10Gi } }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: valex-learner
spec:
  replicas: 1
  strategy: { type: Recreate }  # one learner per run folder, never two
  selector: { matchLabels: { app: valex-learner } }
  template:
    metadata: { labels: { app: valex-learner } }
    spec:
      securityContext: { fsGroup: 10001 }  # the run folder's volume, writable by the container's group
      containers:
        - name: learner
          image: valex:0.1.0
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
            seccompProfile: { type: RuntimeDefault }
          # Both policies, a batch and the ingest queue (256 MiB at most); updates use two cores.
          resources:
            requests: { cpu: "2", memory: 2Gi }
            limits: { cpu: "2", memory: 16Gi }
          env:
            - { name: RUN, value: hopper-m1 }
            - { name: CONFIG, value: /opt/valex/configs/hopper-m1.toml }
            - { name: ACTORS, value: "2" }
            - { name: TRAIN_ARGS, value: "" }
            - { name: HOME, value: /tmp }  # the root file system is read-only
          command: ["sh", "-c"]
          args:
            - >-
              net="--zenoh-mode client --connect tls/valex-router:7447 --zenoh-config /etc/valex/zenoh/learner.json5";
              if [ -d /runs/$RUN/checkpoints ]; then exec valex-learner train --resume /runs/$RUN $net $TRAIN_ARGS;
              else exec valex-learner train --config $CONFIG --name $RUN --run-dir /runs/$RUN
              --set rollout.actors=$ACTORS $net $TRAIN_ARGS; fi
          volumeMounts:
            - { name: runs, mountPath: /runs }
            - { name: certs, mountPath: /etc/valex/certs, readOnly: true }
            - { name: zenoh, mountPath: /etc/valex/zenoh, readOnly: true }
            - { name: tmp, mountPath: /tmp }
      volumes:
        - name: tmp
          emptyDir: { sizeLimit: 1Gi }
        - name: runs
          persistentVolumeClaim: { claimName: valex-runs }
        - name: certs
          secret: { secretName: valex-certs, items: [{ key: ca.pem, path: ca.pem }, { key: learner.pem, path: learner.pem }, { key: learner.key, path: learner.key }] }
        - name: zenoh
          configMap: { name: valex-zenoh }
