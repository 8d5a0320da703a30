# Actors, scaled with `kubectl scale statefulset valex-actor --replicas N` (N ≤ the certificates
# made, and rollout.actors = N). A StatefulSet rather than a Deployment: the router's ACL binds
# an actor id to its certificate's CN, so every replica needs a stable id, its pod name
# (valex-actor-0, valex-actor-1, ...), and picks its own certificate and config by it.
apiVersion: v1
kind: Service
metadata:
  name: valex-actor
spec:
  clusterIP: None  # headless: the StatefulSet's pod identities; actors listen on nothing
  selector: { app: valex-actor }
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: valex-actor
spec:
  replicas: 2
  podManagementPolicy: Parallel
  serviceName: valex-actor
  selector: { matchLabels: { app: valex-actor } }
  template:
    metadata: { labels: { app: valex-actor } }
    spec:
      containers:
        - name: actor
          image: valex:0.1.0
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
            seccompProfile: { type: RuntimeDefault }
          # Two cores and their envs' memory: a runaway env is stopped by its own limit.
          resources:
            requests: { cpu: "1", memory: 1Gi }
            limits: { cpu: "2", memory: 4Gi }
          env:
            - { name: RUN, value: hopper-m1 }
            - { name: ENV, value: Hopper-v5 }
            - { name: HOME, value: /tmp }  # the root file system is read-only
            - name: ID
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
          command: ["sh", "-c"]
          args:
            - >-
              exec valex-actor --env $ENV --run $RUN --actor-id $ID --seed $((10000 * (${ID##*-} + 1)))
              --connect tls/valex-router:7447 --zenoh-config /etc/valex/zenoh/$ID.json5
          volumeMounts:
            - { name: certs, mountPath: /etc/valex/certs, readOnly: true }
            - { name: zenoh, mountPath: /etc/valex/zenoh, readOnly: true }
            - { name: tmp, mountPath: /tmp }
      volumes:
        - name: tmp
          emptyDir: { sizeLimit: 1Gi }
        - name: certs
          secret: { secretName: valex-certs }
        - name: zenoh
          configMap: { name: valex-zenoh }
