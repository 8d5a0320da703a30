# The image the manifests run (valex:0.1.0, build-image.sh tags it by actor-py's version): valex-learner and valex-actor on PATH, presets in
# /opt/valex/configs. It builds from what a machine without an image registry reaches: a Debian
# bookworm root file system made by mmdebstrap (Python 3.11 from Debian), the learner built on the
# host (bookworm's glibc) and the wheels of actor-py and its dependencies. build-image.sh makes
# that context and builds this with buildah:
#   deploy/kubernetes/build-image.sh            # context: rootfs.tar, valex-learner, wheels/, configs/
FROM scratch
ADD rootfs.tar /
COPY valex-learner /usr/local/bin/valex-learner
COPY configs /opt/valex/configs
COPY wheels /tmp/wheels
# The venv at /opt/valex/.venv is where the learner looks for local actors' Python, as in a checkout.
RUN python3 -m venv /opt/valex/.venv \
 && /opt/valex/.venv/bin/pip install --no-cache-dir --no-index --find-links /tmp/wheels valex \
 && rm -rf /tmp/wheels
ENV PATH=/opt/valex/.venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
WORKDIR /opt/valex
# Not root: the manifests also ask for it (runAsNonRoot, uid 10001) and mount a read-only root file
# system, with HOME on the writable /tmp.
ENV HOME=/tmp
USER 10001:10001
