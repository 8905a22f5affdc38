"""Issue 24: ``fleet replay --check`` on a recording it cannot check says why, in one line, exit
code 2 (a bad input, as for a file without a scenario; exit 1 stays "checked: commands differ
beyond the tolerances"). Recordings are written by the recorder's own tap and sink."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fleet.cli import main as fleet_main
from fleet.control.driver import DriverGroup
from fleet.control.spec import fleet_spec
from fleet.control.values import PoseSample, SonarSample
from fleet.observe.errors import ObserveError
from fleet.observe.record import McapSink
from fleet.observe.replay import check_inproc
from fleet.observe.tap import FleetTap
from fleet.schemas import keys
from fleet.schemas.config import load_scenario
from fleet.schemas.messages import Message, Pose, SonarScan, VelocityCommand, encode

FLEET = "chk"
T0_NS = 1_700_000_000 * 10**9
STEP_NS = 100_000_000  # 10 Hz
STEPS = 20


def _write(
    path: Path,
    *,
    first_seq: int = 1,
    v_m_s: float = 0.0,
    mode: str = "centralized",
    robots: tuple[int, ...] | None = None,
) -> Path:
    """case1 (two robots) standing (or driving at ``v_m_s``) for 2 s: poses and sonar scans, no
    commands; only ``robots``' messages when given."""
    sc = load_scenario("case1")
    tap = FleetTap(FLEET, sc, scene_rate_hz=10.0)
    with McapSink(path, {"fleet": FLEET, "scenario": "case1", "mode": mode}, sc) as sink:
        for k in range(STEPS):
            t, seq = T0_NS + k * STEP_NS, first_seq + k
            for r in sc.robots:
                if robots is not None and r.id not in robots:
                    continue
                pose = Pose(
                    robot_id=r.id,
                    seq=seq,
                    stamp_ns=seq,
                    x_m=r.start_m[0] + v_m_s * k * 0.1,
                    y_m=r.start_m[1],
                    theta_rad=0.0,
                    v_m_s=v_m_s,
                    omega_rad_s=0.0,
                )
                scan = SonarScan(
                    robot_id=r.id,
                    seq=seq,
                    stamp_ns=seq,
                    model=r.model,
                    ranges_m=(5.0,) * 8,
                    ages_s=(0.0,) * 8,
                )
                samples: list[tuple[str, Message]] = [
                    (keys.pose(FLEET, r.id), pose),
                    (f"{keys.robot_prefix(FLEET, r.id)}/sonar", scan),
                ]
                for key, msg in samples:
                    for frame in (*tap.periodic(t), *tap.on_sample(key, encode(msg), t)):
                        sink.write(frame)
    return path


def _check_line(path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """The one stderr line of ``fleet replay PATH --check``, which must exit 2."""
    assert fleet_main(["replay", str(path), "--check"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"fleet replay: {path}: cannot check"), lines[0]
    return lines[0]


def test_a_recording_started_mid_run_is_refused_with_the_reason(tmp_path, capsys):
    path = _write(tmp_path / "mid.mcap", first_seq=43, v_m_s=0.4)
    line = _check_line(path, capsys)
    assert "the recording starts mid-run: robot 1's first pose (sample 43) moves at 0.40 m/s" in (
        line
    )
    assert line.endswith(
        "--check needs a recording from the run's start (fleet run --record, or fleet record "
        "started before the agents)"
    )


def test_a_robot_without_poses_is_named(tmp_path, capsys):
    line = _check_line(_write(tmp_path / "one.mcap", robots=(1,)), capsys)
    assert "no pose of robots [2] in the recording" in line


def test_a_recording_without_commands_says_so(tmp_path, capsys):
    line = _check_line(_write(tmp_path / "quiet.mcap"), capsys)
    assert line.endswith("no master's commands (cmd_vel) in the recording to compare")
    with pytest.raises(ObserveError, match=r"no master's commands \(cmd_vel\) of robot 2"):
        check_inproc(tmp_path / "quiet.mcap", robot=2)


def test_a_decentralized_recording_is_refused(tmp_path, capsys):
    line = _check_line(_write(tmp_path / "dec.mcap", mode="decentralized"), capsys)
    assert "cannot check a decentralized run" in line


def _master_run(path: Path, *, lag_ns: int, drop: tuple[int, int] | None = None) -> Path:
    """case1's two robots driving head-on under an in-process master whose copy of robot 2's
    pose arrives ``lag_ns`` after the recorder's (robot 1 steps on robot 2's previous one),
    while the recorder logs each pose before either scan: the recorded poses, scans and the
    master's commands with their sightings, without robot ``drop``'s (id, seq) scan."""
    sc = load_scenario("case1")
    spec = fleet_spec(sc)
    group = DriverGroup(spec)
    discs = {rid: spec.models[spec.index(rid)].n_sonars for rid in spec.ids}
    tap = FleetTap(FLEET, sc, scene_rate_hz=10.0)
    state = {r.id: [*r.start_m[:2], 0.0 if r.id == 1 else math.pi, 0.0, 0.0] for r in sc.robots}
    with McapSink(path, {"fleet": FLEET, "scenario": "case1", "mode": "centralized"}, sc) as sink:

        def log(key: str, msg: Message, t_ns: int) -> None:
            for frame in (*tap.periodic(t_ns), *tap.on_sample(key, encode(msg), t_ns)):
                sink.write(frame)

        for k in range(STEPS * 3):
            t, seq = T0_NS + k * STEP_NS, k + 1
            poses = {
                rid: Pose(robot_id=rid, seq=seq, stamp_ns=t, x_m=x, y_m=y, theta_rad=th,
                          v_m_s=v, omega_rad_s=w)
                for rid, (x, y, th, v, w) in state.items()
            }  # fmt: skip
            scans = {
                r.id: SonarScan(robot_id=r.id, seq=seq, stamp_ns=t, model=r.model,
                                ranges_m=(5.0,) * discs[r.id], ages_s=(0.0,) * discs[r.id])
                for r in sc.robots
            }  # fmt: skip
            for rid in (1, 2):
                log(keys.pose(FLEET, rid), poses[rid], t + rid)
            for rid in (1, 2):
                if (rid, seq) != drop:
                    log(f"{keys.robot_prefix(FLEET, rid)}/sonar", scans[rid], t + 2 + rid)
            for rid in (1, 2):
                now = t + 10 + (lag_ns if rid == 2 else 0)
                group.observe_pose(PoseSample.from_pose(poses[rid], now))
                if k == 0 and rid == 2:
                    group.fix_goals()
                if k == 0:
                    continue
                res = group.step(
                    PoseSample.from_pose(poses[rid], now), SonarSample.from_scan(scans[rid]), now
                )
                seen = tuple(
                    (o.robot_id, held.seq, now - held.arrived_ns, o.reached)
                    for o in res.others
                    if (held := group.book.held(o.robot_id)) is not None
                )
                cmd = VelocityCommand(
                    robot_id=rid,
                    v_m_s=res.v_m_s,
                    omega_rad_s=res.omega_rad_s,
                    answers_seq=seq,
                    answers_stamp_ns=t,
                    source="master",
                    sightings=seen,
                    previous_seq=seq - 1 if k > 1 else -1,
                )
                log(keys.cmd_vel(FLEET, rid), cmd, now + 1)
                x, y, th, _, _ = state[rid]
                dt_s = STEP_NS / 1e9
                state[rid] = [x + res.v_m_s * dt_s * math.cos(th),
                              y + res.v_m_s * dt_s * math.sin(th),
                              th + res.omega_rad_s * dt_s, res.v_m_s, res.omega_rad_s]  # fmt: skip
    return path


def test_the_check_recomputes_the_masters_steps_on_what_it_held(tmp_path):
    """Robot 1's steps saw robot 2's previous pose (the master's copy came 60 ms late), the
    recorder logged the newer one first: the check steps on what the commands say the master
    held, and its commands come out exactly; another navigator does not; a scan the recorder
    lost ends robot 1's complete history there."""
    path = _master_run(tmp_path / "run.mcap", lag_ns=60_000_000)
    result = check_inproc(path)
    assert result.matched == result.recorded == 2 * (STEPS * 3 - 1)
    assert (result.gap, result.complete) == (None, result.matched)
    assert (result.complete_max_dv_m_s, result.complete_max_domega_rad_s) == (0.0, 0.0)
    assert result.fraction_within(0.0, 0.0) == 1.0
    other = check_inproc(path, navigator="paper")  # no robot-robot avoidance
    assert other.complete_max_dv_m_s > 0.05 or other.complete_max_domega_rad_s > 0.1
    lost = check_inproc(_master_run(tmp_path / "lost.mcap", lag_ns=60_000_000, drop=(1, 30)))
    assert lost.gap == (1, 30)
    assert lost.recorded == result.recorded
    assert lost.complete == (STEPS * 3 - 1) + 28  # robot 2's, and robot 1's samples 2-29
    assert lost.complete_max_dv_m_s == 0.0
    assert "robot 1's step on sample 30 is not in the recording" in lost.describe()
