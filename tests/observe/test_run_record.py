"""``fleet run case1 --record`` as real processes: the recording's channels, counts within the
run's rates, schemas that validate every message, scene entities of every robot; then
``fleet replay --check`` (in-process controller) reproduces its commands, ``fleet replay`` on
Zenoh into a real ``fleet master`` process gets them back, and ``--render`` draws every robot."""

from __future__ import annotations

import json
import os
import signal
import subprocess

import pytest
from observekit import read_mcap, scene_entities, validate_json

from fleet.bus import free_port
from fleet.observe.render import render_recording
from fleet.observe.replay import check_inproc, load_recording
from testkit import fleet_argv, wait_for

pytestmark = pytest.mark.slow

# Replayed commands match the recorded ones within these (m/s, rad/s). ``--check`` steps on what
# the master's commands say it held (the samples it answered, the other robots' poses, their ages
# and reached flags), not on the recorder's arrivals, so a robot's commands come out as the
# master's (measured: 0.0000 in most runs, at most 0.017 m/s) until the first sample of that
# robot the recorder lost (poses and scans reach it best effort: ~1 % of samples on a box at
# load 10): a step missed there can flip a navigator decision for dozens of samples (one lost
# scan: 40), so the commands after it are not held to the tolerances. A real master on Zenoh
# steps on its own arrivals: its commands differ by about that much.
TOL_V_M_S = 0.05
TOL_OMEGA_RAD_S = 0.1


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "case1"
    proc = subprocess.Popen(
        fleet_argv(
            "run",
            "case1",
            "--mode",
            "centralized",
            "--time-scale",
            "3",
            "--record",
            "--quiet",
            "--out",
            str(out),
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        stdout, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 0, stdout.decode(errors="replace")
    return out


def test_recording_of_a_run(recorded_run):
    path = recorded_run / "run.mcap"
    summary, items, metadata, attachments = read_mcap(path)
    assert summary is not None
    assert summary.statistics.message_count == len(items)
    assert metadata["fleet"]["mode"] == "centralized"
    assert "scenario.json" in attachments
    report = json.loads((recorded_run / "report.json").read_text())
    wall_s = report["wall_s"]
    counts: dict[str, int] = {}
    entities: dict[str, set[str]] = {}
    pose_seqs: dict[int, list[int]] = {}
    answers: dict[int, list[int]] = {}
    for schema, channel, message in items:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.message_encoding == "json":
            validate_json(schema.data, message.data, schema.name)
            body = json.loads(message.data)
            if channel.topic.endswith("/pose") and channel.topic.startswith("/robot/"):
                pose_seqs.setdefault(int(channel.topic.split("/")[2]), []).append(body["seq"])
            elif channel.topic.endswith("/cmd_vel"):
                answers.setdefault(int(channel.topic.split("/")[2]), []).append(body["answers_seq"])
        else:
            entities.setdefault(channel.topic, set()).update(scene_entities(message.data))
    for rid in (1, 2):
        for leaf in ("pose", "sonar", "cmd_vel", "status", "goal"):
            assert counts.get(f"/robot/{rid}/{leaf}", 0) > 0, leaf
        # SIPs at 10 Hz x time scale 3; statuses at 2 Hz: counts bounded by the wall time.
        assert 30 <= counts[f"/robot/{rid}/pose"] <= 30 * wall_s + 30
        assert counts[f"/robot/{rid}/status"] <= 2 * wall_s + 4
        # The master answers samples from its first command on (before, it waits for the robots
        # and fixes goals, for as long as the box's load makes it): every command answers a pose
        # the agent published, in order, and from the first answer on hardly a pose goes
        # unanswered (a sonar scan overtaken by the next pose skips a sample; measured: none of
        # ~470). The recorder may join after the first samples (a loaded box): from its first pose
        # on. Poses are published best effort (Zenoh drops rather than queues when a link is
        # full), so on a loaded box the recorder can miss one the master got (CI: 1 of ~235; a
        # box at load 15: 6 of 195): a command may answer a gap in the recorded sequence (counted
        # as a gap), and gaps stay few.
        recorded = pose_seqs[rid]
        answered = [seq for seq in answers[rid] if seq >= recorded[0]]
        gaps = set(range(recorded[0], max(recorded[-1], answered[-1]) + 1)) - set(recorded)
        assert len(gaps) <= 0.1 * len(recorded), sorted(gaps)
        assert answered == sorted(answered)
        due = [seq for seq in recorded if seq >= answered[0]]
        assert len(set(due) - set(answered)) <= 0.05 * len(due), (len(due), len(answered))
        assert counts[f"/alive/robot/{rid}"] >= 1
        assert f"robot/{rid}" in entities["/scene/robots"]
        assert f"goal/{rid}" in entities["/scene/robots"]
    assert counts["/sim/truth"] > 0
    assert counts["/alive/master"] >= 1


def test_replay_check_reproduces_commands(recorded_run):
    result = check_inproc(recorded_run / "run.mcap")
    assert result.matched >= 0.95 * result.recorded
    # Recomputed on exactly what the master held (a robot's commands before a sample the
    # recorder lost), and none differs: some are always there (the first command of a robot
    # answers its first recorded sample).
    assert result.complete > 0, result.describe()
    assert result.complete_max_dv_m_s <= TOL_V_M_S, result.describe()
    assert result.complete_max_domega_rad_s <= TOL_OMEGA_RAD_S, result.describe()


def test_replay_check_cli(recorded_run):
    out = subprocess.run(
        fleet_argv(
            "replay",
            str(recorded_run / "run.mcap"),
            "--check",
            "--json",
            "--robot",
            "1",
        ),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode in (0, 1), out.stderr  # 1: some difference beyond the tolerances
    body = json.loads(out.stdout)
    assert body["complete_max_dv_m_s"] <= TOL_V_M_S
    assert body["matched"] > 0
    assert body["worst"][0] == 1


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM the process group of ``proc``, then SIGKILL it if it is still there after 10 s."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def test_replay_on_zenoh_into_a_real_master(recorded_run, tmp_path):
    """``fleet replay`` publishes the recorded poses, sonar and statuses (and the robots'
    liveliness) as another fleet; a real ``fleet master`` process answers on ``cmd_vel``; the
    replayer matches its commands to the recorded ones by (robot, answers_seq). The master steps
    on its own receive times, so the tolerances are those of ``--check``; it misses the samples
    that come before it has fixed the goals, hence 90 % matched."""
    path = recorded_run / "run.mcap"
    rec = load_recording(path)
    robots = sorted({m.msg.robot_id for m in rec.messages if m.topic.endswith("/pose")})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "fleet.toml"
    config.write_text(
        f'fleet = "replayt"\nscenario = "{rec.metadata["scenario"]}"\nmode = "centralized"\n'
        f'consensus = "{rec.metadata["consensus"]}"\n\n[zenoh]\nmode = "peer"\n'
        f'listen = ["{endpoint}"]\nmulticast_scouting = false\n\n'
        + "".join(f'[[robots]]\nid = {r}\nlink = "tcp:127.0.0.1:{8100 + r}"\n\n' for r in robots),
        encoding="utf-8",
    )
    log_path = tmp_path / "master.log"
    with log_path.open("wb") as log_fh:
        master = subprocess.Popen(
            fleet_argv("master", "--config", str(config)),
            stdout=log_fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    replay = None
    try:
        # The master logs its mode once its subscribers are declared.
        assert wait_for(
            lambda: "centralized mode" in log_path.read_text(errors="replace"), timeout_s=60.0
        ), log_path.read_text(errors="replace")
        replay = subprocess.Popen(
            fleet_argv(
                "replay",
                str(path),
                "--fleet",
                "replayt",
                "--zenoh-connect",
                endpoint,
                "--json",
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        stdout, stderr = replay.communicate(timeout=180)
    finally:
        for proc in (replay, master):
            if proc is not None:
                _stop(proc)
    assert replay.returncode == 0, stderr.decode(errors="replace")
    body = json.loads(stdout)
    cmds = body["commands"]
    assert body["published"] > 0
    assert cmds["matched"] >= 0.9 * cmds["recorded"], (cmds, log_path.read_text(errors="replace"))
    assert cmds["p99_dv_m_s"] <= TOL_V_M_S, cmds
    assert cmds["p99_domega_rad_s"] <= TOL_OMEGA_RAD_S, cmds


def test_render_of_the_run(recorded_run, tmp_path):
    out = tmp_path / "scene.png"
    res = render_recording(recorded_run / "run.mcap", out)
    assert out.stat().st_size > 10_000
    assert res.robots == (1, 2)
    assert (res.footprints, res.headings, res.hands, res.goals, res.trajectories) == (2,) * 5
    assert res.echoes > 0
