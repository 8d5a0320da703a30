# The zenoh router every actor and the learner connect to, over TLS with mutual authentication;
# its access control binds each actor's certificate CN to that actor's keys. Secret valex-certs
# and ConfigMap valex-zenoh: see deploy/README.md "Kubernetes". zenohd can replace the command
# (`zenohd -c /etc/valex/zenoh/router.json5 -l tls/0.0.0.0:7447`): the config is the same.
apiVersion: v1
kind: Service
metadata:
  name: valex-router
spec:
  selector: { app: valex-router }
  ports: [{ name: zenoh, port: 7447, targetPort: 7447 }]
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: valex-router
spec:
  replicas: 1
  selector: { matchLabels: { app: valex-router } }
  template:
    metadata: { labels: { app: valex-router } }
    spec:
      containers:
        - name: router
          image: valex:0.1.0
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
            seccompProfile: { type: RuntimeDefault }
          resources:
            requests: { cpu: 500m, memory: 256Mi }
            limits: { cpu: "1", memory: 2Gi }
          command: ["valex-learner", "router", "--zenoh-config", "/etc/valex/zenoh/router.json5", "--listen", "tls/0.0.0.0:7447"]
          ports: [{ containerPort: 7447 }]
          volumeMounts:
            - { name: certs, mountPath: /etc/valex/certs, readOnly: true }
            - { name: zenoh, mountPath: /etc/valex/zenoh, readOnly: true }
      volumes:
        - name: certs
          secret: { secretName: valex-certs, items: [{ key: ca.pem, path: ca.pem }, { key: router.pem, path: router.pem }, { key: router.key, path: router.key }] }
        - name: zenoh
          configMap: { name: valex-zenoh }
