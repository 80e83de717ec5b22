"""The CLI and the shipped files as the lab meets them (issue 22, item 6): rig files that work
under the unit, a permission error that names the group to join, a scenario's ignored rig
section said out loud, and a command table that lists every command."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import sys
import tempfile
import traceback
from pathlib import Path

import pytest
import yaml
from daemon_util import SINE_TEST, Served

from rtht.cli import build_parser, main
from rtht.config import load_rig

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
NOBODY, NOGROUP = 65534, 65534
UNIT_RIGS = ["rig-sim.yaml", "rig-can.yaml"]  # what the README installs as /etc/rtht/rig.yaml


def unit_settings(path: Path) -> dict[str, list[str]]:
    """The unit file's settings, each key with all its values (systemd allows a key again)."""
    out: dict[str, list[str]] = {}
    for raw in path.read_text().splitlines():
        text = raw.strip()
        if text and not text.startswith(("#", ";", "[")) and "=" in text:
            key, value = text.split("=", 1)
            out.setdefault(key.strip(), []).extend(value.split())
    return out


# --- the shipped rig files and the unit ------------------------------------------------------


@pytest.mark.parametrize("name", UNIT_RIGS)
def test_the_shipped_unit_rigs_have_the_paths_the_unit_provides(name):
    """Issue 22: deploy/rig-sim.yaml had relative run/rtht.sock and logs, which the unit (cwd
    /, ProtectSystem=strict) can neither bind nor write."""
    unit = unit_settings(DEPLOY / "rtht.service")
    rig = load_rig(DEPLOY / name)
    sock, logs = Path(rig.daemon.socket), Path(rig.log_dir)
    runtime = [Path("/run", d) for d in unit["RuntimeDirectory"]]
    state = [Path("/var/lib", d) for d in unit["StateDirectory"]]
    writable = [Path(d.lstrip("-")) for d in unit.get("ReadWritePaths", [])] + state
    assert sock.is_absolute() and sock.parent in runtime, (sock, runtime)
    assert logs.is_absolute() and any(logs.is_relative_to(d) for d in state), (logs, state)
    assert any(logs.is_relative_to(d) for d in writable)
    groups = unit.get("SupplementaryGroups", []) + unit.get("Group", [])
    assert rig.daemon.group in groups, (rig.daemon.group, groups)  # or the chown fails
    assert "/etc/rtht/rig.yaml" in unit["ExecStart"]  # the file the README copies it to
    installs = [ln for ln in (REPO / "README.md").read_text().splitlines() if "install -d" in ln]
    assert any(str(logs) in ln.split() for ln in installs), installs  # the README creates it


def test_the_dev_rig_is_the_unit_rig_with_paths_a_user_may_use():
    """The README's try-it command serves deploy/rig-sim-dev.yaml as a user: the same rig as
    deploy/rig-sim.yaml, but a socket in /tmp, no group and logs under the working directory."""
    unit, dev = (
        yaml.safe_load((DEPLOY / n).read_text()) for n in ("rig-sim.yaml", "rig-sim-dev.yaml")
    )
    paths = {}
    for rig in (unit, dev):  # everything but the paths must be the same
        paths[id(rig)] = (
            rig.pop("log_dir"),
            rig["daemon"].pop("socket"),
            rig["daemon"].pop("group"),
        )
    assert dev == unit
    assert paths[id(dev)] == ("logs", "/tmp/rtht.sock", None)
    load_rig(DEPLOY / "rig-sim-dev.yaml")  # and it is a valid rig
    readme = (REPO / "README.md").read_text()
    assert "rtht serve --config deploy/rig-sim-dev.yaml --socket /tmp/rtht.sock" in readme


# --- a permission error names the group to join ----------------------------------------------


def _cli_as(uid: int, gid: int, argv: list[str]) -> tuple[int, str]:
    """(exit code, stderr) of ``rtht ARGV`` in a forked child running as another user (the
    kernel's real permission check on the socket, the CLI's real output)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: drop to the user, run the CLI, report through the pipe, leave
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
            sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
            try:
                rc = main(argv)
            except BaseException:  # noqa: BLE001 - a traceback is what the test must see
                rc = -1
                sys.stderr.write(traceback.format_exc())
            os.write(w, json.dumps([rc, sys.stderr.getvalue()]).encode())
        finally:
            os._exit(0)
    os.close(w)
    chunks = []
    while chunk := os.read(r, 65536):
        chunks.append(chunk)
    os.close(r)
    os.waitpid(pid, 0)
    rc, err = json.loads(b"".join(chunks))
    return rc, err


@pytest.fixture
def daemon_of_group_daemon(tmp_path):
    """A running daemon whose socket (mode 0660) belongs to the group ``daemon``, in a
    directory anyone may search."""
    sock_dir = Path(tempfile.mkdtemp(prefix="rtht-group-", dir="/tmp"))
    sock_dir.chmod(0o755)
    d = Served(tmp_path, sock=str(sock_dir / "rtht.sock"), daemon={"group": "daemon"})
    try:
        yield d
    finally:
        assert d.close() == 0, d.stderr()
        shutil.rmtree(sock_dir, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_a_user_outside_the_socket_group_is_told_which_group_to_join(daemon_of_group_daemon):
    """Issue 22: "no daemon at /run/rtht/rtht.sock: Permission denied" while the daemon ran."""
    d = daemon_of_group_daemon
    assert os.stat(d.sock).st_gid == 1 and os.stat(d.sock).st_mode & 0o777 == 0o660
    rc, err = _cli_as(NOBODY, NOGROUP, ["status", "--socket", d.sock])
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "no daemon" not in err
    assert (
        f"{d.sock}: Permission denied: the socket exists (mode 0660) and belongs to group "
        "daemon; join it: sudo usermod -aG daemon nobody, then log in again" in err
    ), err
    assert d.status()["state"] == "hold"  # it was running all along


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_a_group_member_kept_out_by_the_socket_mode_is_told_so(daemon_of_group_daemon):
    d = daemon_of_group_daemon
    os.chmod(d.sock, 0o600)
    rc, err = _cli_as(NOBODY, 1, ["estop", "--socket", d.sock])
    assert rc == 2 and "belongs to group daemon, which nobody is in" in err, err
    assert "usermod" not in err  # joining would not help


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_a_socket_that_cannot_be_looked_at_says_so(tmp_path):
    """A socket in a directory the user may not search: stat fails too; one line, no guess."""
    hidden = Path(tempfile.mkdtemp(prefix="rtht-hidden-", dir="/tmp"))  # mode 0700, root's
    try:
        import socket

        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.bind(str(hidden / "rtht.sock"))
        s.listen(1)
        rc, err = _cli_as(NOBODY, NOGROUP, ["status", "--socket", str(hidden / "rtht.sock")])
        s.close()
    finally:
        shutil.rmtree(hidden, ignore_errors=True)
    assert rc == 2 and "Permission denied, and it cannot be looked at" in err, err


# --- rtht start says when the scenario's rig section is ignored ------------------------------


def scenario_file(tmp_path: Path, stroke: float) -> Path:
    """SINE_TEST as a scenario whose rig section has another stroke than the daemon's."""
    rig = {"backend": "sim", "limits": {"stroke": stroke, "velocity": 5.0, "force": 200.0}}
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump({"test": SINE_TEST, "rig": rig}))
    return path


@pytest.mark.slow
def test_start_of_a_scenario_names_the_ignored_rig_and_the_limits_that_apply(tmp_path, capsys):
    """Issue 22: fig11's 0.3 m stroke became the daemon rig's 0.1 m with no word said."""
    d = Served(tmp_path)
    try:
        path = scenario_file(tmp_path, 0.3)
        # ok, or refused by the daemon (a rig not yet at rest): the note comes first either way
        rc = main(["start", str(path), "--socket", d.sock])
        out, err = capsys.readouterr()
        assert (rc, out[:14]) == (0, "rtht start: ok") or "rtht start: refused" in err, err
        note = err.splitlines()[:1]
        assert note, (out, err)
        assert f"{path}: the scenario's rig section is ignored" in note[0]
        assert (
            "the daemon's rig 'test-sim' limits apply: stroke 0.1 m (the file's 0.3 m), "
            "velocity 5 m/s, force 200 N" in note[0]
        )  # the same velocity: no "file's"
        assert "velocity 5 m/s (" not in note[0]
        d.wait_ended()
        assert [ln for ln in err.splitlines() if "note" in ln] == note  # one note, no more
        bare = tmp_path / "bare.yaml"
        bare.write_text(yaml.safe_dump(SINE_TEST))
        main(["start", str(bare), "--socket", d.sock, "--json"])  # ok, or refused: no matter
        out, err = capsys.readouterr()
        assert isinstance(json.loads(out)["ok"], bool) and err == ""  # no rig to ignore: no note
    finally:
        assert d.close() == 0, d.stderr()


# --- the command table ------------------------------------------------------------------------


def test_the_user_guide_command_table_lists_every_command():
    """Every subcommand ``rtht --help`` lists, and --version, has a row of its own."""
    guide = (REPO / "docs" / "user-guide.md").read_text()
    table = guide.split("## Commands", 1)[1].split("\n\n", 2)[1]
    firsts = [row.split("|")[1] for row in table.splitlines() if row.startswith("| `rtht")]
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    names = [*sub.choices, "--version"]
    missing = [n for n in names if not any(re.search(rf"`rtht {re.escape(n)}[ `]", c)
                                           for c in firsts)]  # fmt: skip
    assert len(names) > 10 and missing == [], missing
