#!/bin/sh
# Supervisor death under a real systemd (issue 22, item 1; docs/daemon.md, "Supervisor death").
#
# Copies a debootstrap tree (Debian bookworm minbase with systemd, python3, python3-venv; by
# default /var/lib/machines/rtht-deb, left untouched), installs the committed repository into
# the copy as the README says (/opt/rtht, its venv from PyPI with constraints.txt, the rtht
# user and rtht-operators group, deploy/rtht.service, deploy/rig-sim.yaml as /etc/rtht/rig.yaml),
# boots it with `systemd-nspawn -b`, starts a test, SIGSTOPs the daemon so WatchdogSec expires
# (systemd then SIGABRTs it), and checks that the orphaned loop ramped to hold, the log is
# complete and names fault.supervisor, the unit restarted only after the old loop had gone,
# and `systemctl status`. Then it checks the live drop-in's address families. Run as root;
# the container and the copy are removed on exit (KEEP=1 keeps the copy). CI does not run it.
#
#   sudo deploy/systemd-nspawn-test.sh [TREE]
set -eu
REPO=$(cd "$(dirname "$0")/.." && pwd)
TREE=${1:-/var/lib/machines/rtht-deb}
WORK=/var/lib/machines/rtht-sd-test-$$
NAME=rtht-sd-$$
NS_PID=
LOG=$(mktemp /tmp/rtht-nspawn-console.XXXXXX)

cleanup() {
    if [ -n "$NS_PID" ] && kill -0 "$NS_PID" 2>/dev/null; then
        leader=$(leader_pid || true)
        kill -TERM "$NS_PID" 2>/dev/null || true  # nspawn: an orderly poweroff of the container
        i=0
        while kill -0 "$NS_PID" 2>/dev/null && [ $i -lt 150 ]; do sleep 0.2; i=$((i + 1)); done
        if kill -0 "$NS_PID" 2>/dev/null; then
            [ -n "$leader" ] && kill -KILL "$leader" 2>/dev/null  # the pid namespace goes with it
            kill -KILL "$NS_PID" 2>/dev/null || true
        fi
        wait "$NS_PID" 2>/dev/null || true
    fi
    [ "${KEEP:-0}" = 1 ] || rm -rf "$WORK"
    rm -f "$LOG"
}
trap cleanup EXIT INT TERM

leader_pid() {  # the container's init: the child of systemd-nspawn running systemd
    for p in $(cat /proc/"$NS_PID"/task/*/children 2>/dev/null); do
        [ "$(cat /proc/"$p"/comm 2>/dev/null)" = systemd ] && { echo "$p"; return 0; }
    done
    return 1
}

inside() {  # run a shell command inside the booted container
    nsenter -t "$(leader_pid)" -a -- /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin \
        /bin/sh -c "$1"
}

say() { printf '== %s\n' "$*"; }

say "copy $TREE -> $WORK"
cp -a --reflink=auto "$TREE" "$WORK"
mkdir -p "$WORK/opt/rtht"
git -C "$REPO" archive HEAD | tar -x -C "$WORK/opt/rtht"
say "installed commit $(git -C "$REPO" rev-parse --short HEAD)"

# the rig file under the unit: absolute paths (socket in RuntimeDirectory, logs in
# StateDirectory, the operators' group), and deadline rules a shared 2-core VM keeps (the
# shipped 5 ms bound trips on it within a second, which is not what this script tests)
sed -e 's#^log_dir:.*#log_dir: /var/lib/rtht/logs#' \
    -e 's#lateness_bound: 0.005, max_consecutive_misses: 10#lateness_bound: 0.2, max_consecutive_misses: 1000#' \
    -e 's#^  socket:.*#  socket: /run/rtht/rtht.sock#' \
    -e 's#^  group:.*#  group: rtht-operators#' \
    "$REPO/deploy/rig-sim.yaml" > "$WORK/opt/rtht/rig-under-unit.yaml"

say "install (venv from PyPI with constraints.txt, user, unit)"
# the host's pip setup, where it has one: its CA bundle (a TLS-intercepting proxy), a local
# wheel directory
BINDS=
CA=${PIP_CERT:-${SSL_CERT_FILE:-}}
[ -n "$CA" ] && [ -f "$CA" ] && cp "$CA" "$WORK/opt/rtht/host-ca.crt"
[ -d /root/.cache/pip ] && BINDS="--bind=/root/.cache/pip:/root/.cache/pip"
[ -n "${PIP_FIND_LINKS:-}" ] && [ -d "$PIP_FIND_LINKS" ] && BINDS="$BINDS --bind-ro=$PIP_FIND_LINKS"
# shellcheck disable=SC2086
systemd-nspawn -q --register=no --keep-unit -D "$WORK" $BINDS \
    --setenv=PIP_FIND_LINKS="${PIP_FIND_LINKS:-}" /bin/sh -ec '
    useradd --system --home /var/lib/rtht --shell /usr/sbin/nologin rtht
    groupadd --system rtht-operators
    python3 -m venv /opt/rtht/.venv
    [ -f /opt/rtht/host-ca.crt ] && export PIP_CERT=/opt/rtht/host-ca.crt
    [ -n "$PIP_FIND_LINKS" ] || unset PIP_FIND_LINKS
    PIP_CONSTRAINT=/opt/rtht/constraints.txt /opt/rtht/.venv/bin/pip install -q /opt/rtht
    install -d -o rtht -g rtht /etc/rtht /var/lib/rtht /var/lib/rtht/logs
    cp /opt/rtht/rig-under-unit.yaml /etc/rtht/rig.yaml
    /opt/rtht/.venv/bin/rtht check /etc/rtht/rig.yaml
    cp /opt/rtht/deploy/rtht.service /etc/systemd/system/
' > "$LOG.install" 2>&1 || { cat "$LOG.install"; exit 1; }
tail -n 3 "$LOG.install"; rm -f "$LOG.install"

say "boot"
systemd-nspawn -q --register=no --keep-unit -b -D "$WORK" -M "$NAME" --console=passive > "$LOG" 2>&1 &
NS_PID=$!
i=0
until leader_pid > /dev/null && inside 'systemctl is-system-running 2>/dev/null |
        grep -qE "running|degraded"'; do
    i=$((i + 1)); [ $i -lt 300 ] || { cat "$LOG"; echo "container did not boot"; exit 1; }
    sleep 0.2
done
inside 'systemctl daemon-reload && systemctl start rtht && systemctl is-active rtht'
RTHT="/opt/rtht/.venv/bin/rtht"
inside "$RTHT status | head -n 3"
TEST=/opt/rtht/sims/scenarios/fig12-mcsmd-case1-initial-gains-noise.yaml  # 60 s, MCSMD
inside "$RTHT start $TEST"
sleep 3
STATUS=$(inside "$RTHT status --json" || true)  # exit 1 in fault-stop
field() { printf '%s' "$STATUS" | python3 -c "import json,sys; print(json.load(sys.stdin)['$1'])"; }
LOOP=$(field loop_pid); LOGGER=$(field logger_pid); MCAP=$(field log)
MAIN=$(inside 'systemctl show -p MainPID --value rtht')
say "running: state $(field state), daemon $MAIN, loop $LOOP, logger $LOGGER, log $MCAP"
[ "$(field state)" = running ] || { echo "the test is not running: $STATUS"; exit 1; }

say "SIGSTOP the daemon: WatchdogSec=5 expires, systemd SIGABRTs it"
T0=$(date +%s.%N)
inside "kill -STOP $MAIN"
i=0
until inside 'test "$(systemctl show -p NRestarts --value rtht)" -ge 1 &&
        systemctl is-active -q rtht'; do
    i=$((i + 1)); [ $i -lt 600 ] || { echo "the unit never restarted"; break; }
    sleep 0.2
done
T1=$(date +%s.%N)
say "restarted after $(python3 -c "print(f'{$T1 - $T0:.1f}')") s"
inside "ps -o pid= -p $LOOP >/dev/null && echo 'old loop STILL ALIVE' || echo 'old loop gone'"
inside "ps -o pid= -p $LOGGER >/dev/null && echo 'old logger STILL ALIVE' || echo 'old logger gone'"

say "journal"
inside 'journalctl -u rtht --no-pager -o short-precise | grep -vE "^-- " | tail -n 40'
say "systemctl status"
inside 'systemctl status rtht --no-pager -n 0 | head -n 12' || true
say "the old test's log, read back"
cat > "$WORK/opt/rtht/check-log.py" <<'EOF'
import sys

import numpy as np

from rtht.log.reader import open_log
from rtht.safety import State

log = open_log(sys.argv[1])
c = log.cycles
states = [e for e in log.events if e["name"] == "state"]
hold, end = states[0]["details"], states[-1]["details"]
f = np.flatnonzero(c["state"] == State.FAULT_STOP)
contiguous = bool((c["seq"] == np.arange(c.size)).all())
print(f"complete={log.complete} records={c.size} seq contiguous={contiguous}")
print("events:", [e["name"] for e in log.events])
print("fault.supervisor:", [e["text"] for e in log.events if e["name"] == "fault.supervisor"])
if f.size:
    i0 = f[0] - 1
    steps = max(float(np.abs(np.diff(c[k][i0:])).max()) for k in ("u", "u_r2"))
    print(f"fault ramp: {f.size} records from u={c['u'][i0]:.6f} u_r2={c['u_r2'][i0]:.6f} to "
          f"hold ({hold['hold_u']}, {hold['hold_u_r2']}); largest step {steps:.2e} m "
          "(limit ramp_rate*velocity*dt = 0.5*5*1e-3 = 2.5e-3 m)")
print(f"last record: state={State(int(c['state'][-1])).label} u={c['u'][-1]} "
      f"u_r2={c['u_r2'][-1]}; summary: reason={end['reason']} state={end['state']}")
EOF
inside "/opt/rtht/.venv/bin/python /opt/rtht/check-log.py $MCAP"
inside "$RTHT status | head -n 4" || true

say "live drop-in"
inside 'systemctl show -p RestrictAddressFamilies rtht'
mkdir -p "$WORK/etc/systemd/system/rtht.service.d"
cp "$REPO/deploy/rtht.service.d/live.conf" "$WORK/etc/systemd/system/rtht.service.d/"
inside 'systemctl daemon-reload && systemctl show -p RestrictAddressFamilies rtht'
inside 'systemctl stop rtht; systemctl show -p Result -p ActiveState rtht'
say "done"
