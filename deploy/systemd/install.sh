#!/usr/bin/env bash
# Installs the units here: the four services, the hardening drop-in every valex-*.service shares
# (valex-.service.d/), and example /etc/default/valex-{learner,actor,serve-env} where none exist. On the
# host itself (no --root) it also adds the system user valex the services run as and gives its
# group read access to the keys in /etc/valex.
#   deploy/systemd/install.sh [--root DIR]
# The checkout is expected at /opt/valex, built (scripts/setup.sh). deploy/systemd/check.py runs
# this with --root into a staged root and verifies the result.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=
[ "${1:-}" = --root ] && { root=${2:?--root needs a folder}; shift 2; }
[ $# -eq 0 ] || { echo "usage: $0 [--root DIR]" >&2; exit 2; }
units=$root/etc/systemd/system
install -d "$units/valex-.service.d" "$root/etc/default"
install -m 0644 "$here"/valex-*.service "$units/"
install -m 0644 "$here/valex-.service.d/hardening.conf" "$units/valex-.service.d/"
for name in learner actor serve-env; do
  [ -e "$root/etc/default/valex-$name" ] || install -m 0644 "$here/valex-$name.default" "$root/etc/default/valex-$name"
done
if [ -z "$root" ]; then
  getent passwd valex >/dev/null || useradd --system --no-create-home --shell /usr/sbin/nologin valex
  if [ -d /etc/valex ]; then
    chgrp -R valex /etc/valex
    chmod 0750 /etc/valex
    chmod 0640 /etc/valex/*.key 2>/dev/null || true
  fi
  systemctl daemon-reload 2>/dev/null || true
fi
echo "installed the valex units into $units"
