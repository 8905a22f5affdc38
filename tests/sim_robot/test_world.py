"""The simulated world: kinematics, limits, sonar, contacts, clearances, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.control.models import P3DX
from fleet.schemas.config import parse_scenario
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.world import CONTACT_RELEASE_M, World

DISC_X = 0.166  # P3-DX front discs 3 and 4 sit 166 mm ahead of the axle.


def scenario(robots: str, obstacles: str = "", noise: str = ""):
    return parse_scenario(f'name = "t"\n{robots}\n{obstacles}\n{noise}')


ONE = '[[robots]]\nid = 1\nmodel = "p3dx"\nstart_m = [0.0, 0.0]\n'
BOX_AHEAD = "[[obstacles.boxes]]\ncenter_m = [{x}, 0.0]\nsize_m = [1.0, 2.0]\n"


def world(robots: str = ONE, obstacles: str = "", noise: str = "", seed: int = 1) -> World:
    return World(scenario(robots, obstacles, noise), np.random.default_rng(seed))


def box_face_at(face_x: float) -> str:
    return BOX_AHEAD.format(x=face_x + 0.5)


def test_straight_drive_covers_distance_minus_ramp():
    w = world()
    w.set_motors(1, True)
    w.set_command(1, 0.3, 0.0)
    w.step(100)  # 2 s at 50 Hz
    ramp = 0.3**2 / (2 * P3DX.max_accel_m_s2)
    truth = w.truth(1)
    assert truth.x_m == pytest.approx(0.6 - ramp, abs=0.005)
    assert truth.y_m == pytest.approx(0.0, abs=1e-9)
    assert truth.v_m_s == pytest.approx(0.3)
    assert w.time_ns == 2_000_000_000
    odom = w.odometry(1)
    assert odom.x_m == pytest.approx(truth.x_m)


def test_acceleration_limits_respected():
    w = world()
    w.set_motors(1, True)
    dt = w.dt_s
    v_prev, w_prev = 0.0, 0.0
    plan = [(1.2, 5.0)] * 150 + [(-1.2, -5.0)] * 200 + [(0.0, 0.0)] * 100
    for v_cmd, w_cmd in plan:
        w.set_command(1, v_cmd, w_cmd)
        w.step()
        s = w.truth(1)
        dv = s.v_m_s - v_prev
        limit = P3DX.max_accel_m_s2 if abs(s.v_m_s) > abs(v_prev) else P3DX.max_decel_m_s2
        assert abs(dv) <= limit * dt + 1e-9
        assert abs(s.omega_rad_s - w_prev) <= P3DX.max_alpha_rad_s2 * dt + 1e-9
        assert abs(s.v_m_s) <= P3DX.max_v_m_s + 1e-9
        assert abs(s.omega_rad_s) <= P3DX.max_omega_rad_s + 1e-9
        v_prev, w_prev = s.v_m_s, s.omega_rad_s
    assert w.truth(1).v_m_s == 0.0


def test_commands_clamped_and_non_finite_stops():
    w = world()
    w.set_motors(1, True)
    w.set_command(1, 50.0, -50.0)
    w.step(200)
    assert w.truth(1).v_m_s == pytest.approx(P3DX.max_v_m_s)
    assert w.truth(1).omega_rad_s == pytest.approx(-P3DX.max_omega_rad_s)
    w.set_command(1, math.nan, 0.1)
    w.step(200)
    assert w.truth(1).v_m_s == 0.0
    assert w.truth(1).omega_rad_s == 0.0


def test_disabled_motors_decelerate_and_ignore_commands():
    w = world()
    w.set_command(1, 0.5, 0.0)  # motors start disabled
    w.step(50)
    assert w.truth(1).x_m == 0.0
    w.set_motors(1, True)
    w.set_command(1, 0.5, 0.0)
    w.step(100)
    assert w.truth(1).v_m_s == pytest.approx(0.5)
    w.set_motors(1, False)
    w.set_command(1, 0.5, 0.0)
    w.step(1)
    assert 0.0 < w.truth(1).v_m_s < 0.5
    w.step(100)
    assert w.truth(1).v_m_s == 0.0


def test_sonar_box_face_at_one_metre():
    w = world(obstacles=box_face_at(DISC_X + 1.0))
    ranges = w.sonar_ranges(1)
    assert ranges.shape == (16,)
    assert ranges[3] == pytest.approx(1.0, abs=0.02)
    assert ranges[4] == pytest.approx(1.0, abs=0.02)
    assert np.all(ranges[8:] == P3DX.sonar_max_m)  # nothing behind
    sub = w.sonar_ranges(1, np.array([4, 3]))
    assert sub.tolist() == [ranges[4], ranges[3]]


def test_sonar_clips_to_min_range():
    w = world(obstacles=box_face_at(DISC_X + 0.05))
    ranges = w.sonar_ranges(1)
    assert ranges[3] == P3DX.sonar_min_m


def test_sonar_sees_circles():
    circle = "[[obstacles.circles]]\ncenter_m = [2.166, 0.0]\nradius_m = 0.5\n"
    r = world(obstacles=circle).sonar_ranges(1)
    assert r[3] == pytest.approx(1.5, abs=0.02)


def test_driving_into_box_is_one_contact_event_and_stops():
    w = world(obstacles=box_face_at(1.0))
    w.set_motors(1, True)
    w.set_command(1, 0.4, 0.0)
    w.step(5 * 50)  # reaches the box after about 2.5 s, then keeps pushing
    front = w.truth(1).x_m + 0.5 * P3DX.length_m
    assert front == pytest.approx(1.0, abs=0.005)
    assert front <= 1.0
    assert w.contact_events_robot_obstacle == 1
    assert w.contact_events_robot_robot == 0
    assert w.in_contact(1)
    assert w.contact_pairs() == (("robot1", "box0"),)
    assert w.is_stalled(1)
    assert w.min_obstacle_clearance(1) < 0.005
    x_before = w.truth(1).x_m
    w.step(100)
    assert w.truth(1).x_m == pytest.approx(x_before, abs=0.005)
    assert w.contact_events_robot_obstacle == 1
    # Back away past the release gap, then hit it again: a second event.
    w.set_command(1, -0.3, 0.0)
    w.step(50)
    assert not w.in_contact(1)
    assert w.min_obstacle_clearance(1) > CONTACT_RELEASE_M
    assert not w.is_stalled(1)
    w.set_command(1, 0.3, 0.0)
    w.step(150)
    assert w.contact_events_robot_obstacle == 2


def test_rotating_against_a_wall_is_blocked():
    wall = "[[obstacles.walls]]\nstart_m = [-2.0, 0.27]\nend_m = [2.0, 0.27]\nthickness_m = 0.05\n"
    w = world(obstacles=wall)
    w.set_motors(1, True)
    w.set_command(1, 0.0, 1.0)
    w.step(100)
    assert w.contact_events_robot_obstacle == 1
    assert w.min_obstacle_clearance(1) < 0.01
    assert abs(w.truth(1).theta_rad) < 0.5


TWO_FACING = (
    '[[robots]]\nid = 1\nmodel = "p3dx"\nstart_m = [0.0, 0.0]\n'
    '[[robots]]\nid = 7\nmodel = "p3at"\nstart_m = [2.0, 0.0]\nheading_deg = 180.0\n'
)


def test_two_robots_see_each_other():
    w = world(TWO_FACING)
    both = w.sonar_batch({1: None, 7: None})
    # The p3at faces the p3dx; its footprint is 0.626 long, so its front face is at 1.687.
    assert both[1][3] == pytest.approx(1.687 - DISC_X, abs=0.02)
    # The p3dx's front face is at 0.2555; the p3at's discs 3/4 are 0.245 ahead of its axle.
    assert both[7][3] == pytest.approx(2.0 - 0.245 - 0.2555, abs=0.02)
    assert w.sonar_all()[7].tolist() == both[7].tolist()
    assert w.robot_separation(1, 7) == pytest.approx(2.0 - 0.2555 - 0.313, abs=1e-9)


def test_robots_driving_into_each_other_stop_with_one_event():
    w = world(TWO_FACING)
    for rid in (1, 7):
        w.set_motors(rid, True)
        w.set_command(rid, 0.4, 0.0)
    w.step(250)
    assert w.contact_events_robot_robot == 1
    assert w.contact_pairs() == (("robot1", "robot7"),)
    assert w.in_contact(1)
    assert w.in_contact(7)
    assert w.robot_separation(1, 7) < 0.01
    assert w.truth(1).x_m < w.truth(7).x_m


def test_specular_miss_at_grazing_angle():
    # A wall at 15 deg to the robot's heading: the front discs' rays meet it 50 deg or more
    # from its normal.
    wall = "[[obstacles.walls]]\nstart_m = [-1.0, -1.0]\nend_m = [5.0, 0.608]\n"
    seen = world(obstacles=wall).sonar_ranges(1)
    assert seen[3] < 2.0
    assert seen[4] < 2.0
    missed = world(obstacles=wall, noise="[noise]\nspecular_max_incidence_deg = 30.0\n")
    r = missed.sonar_ranges(1)
    assert r[3] == P3DX.sonar_max_m
    assert r[4] == P3DX.sonar_max_m
    # A wall faced head on is still seen under the same limit.
    facing = world(
        obstacles=box_face_at(DISC_X + 1.0), noise="[noise]\nspecular_max_incidence_deg = 30.0\n"
    )
    assert facing.sonar_ranges(1)[3] == pytest.approx(1.0, abs=0.02)


NOISY = (
    "[noise]\nsonar_range_std_m = 0.02\nsonar_dropout_prob = 0.1\n"
    "odom_v_std_frac = 0.05\nodom_omega_std_frac = 0.05\n"
)


def run_noisy(seed: int) -> tuple[list[float], tuple[float, float, float]]:
    w = world(obstacles=box_face_at(3.0), noise=NOISY, seed=seed)
    w.set_motors(1, True)
    w.set_command(1, 0.3, 0.2)
    readings = []
    for _ in range(20):
        w.step(5)
        readings.extend(w.sonar_ranges(1).tolist())
    o = w.odometry(1)
    return readings, (o.x_m, o.y_m, o.theta_rad)


def test_noise_reproducible_with_same_seed():
    a, b, c = run_noisy(5), run_noisy(5), run_noisy(6)
    assert a == b
    assert a != c
    readings = np.array(a[0])
    assert np.any(readings == P3DX.sonar_max_m)  # some dropouts


def test_odometry_noise_drifts_from_truth():
    w = world(noise=NOISY)
    w.set_motors(1, True)
    w.set_command(1, 0.5, 0.3)
    w.step(500)
    t, o = w.truth(1), w.odometry(1)
    assert math.hypot(t.x_m - o.x_m, t.y_m - o.y_m) > 1e-4


def test_set_pose_moves_truth_not_odometry_and_reset_odometry():
    w = world()
    w.set_pose(1, 2.0, -1.0, math.pi / 2)
    assert (w.truth(1).x_m, w.truth(1).y_m) == (2.0, -1.0)
    assert w.odometry(1).x_m == 0.0
    w.set_motors(1, True)
    w.set_command(1, 0.3, 0.0)
    w.step(50)
    assert w.truth(1).y_m > -1.0
    assert w.odometry(1).x_m > 0.0
    w.reset_odometry(1)
    o = w.odometry(1)
    assert (o.x_m, o.y_m, o.theta_rad) == (0.0, 0.0, 0.0)
    with pytest.raises(SimError):
        w.set_pose(1, math.inf, 0.0, 0.0)


def test_start_pose_and_odometry_frame():
    robots = '[[robots]]\nid = 3\nmodel = "p3at"\nstart_m = [1.5, 2.5]\nheading_deg = 90.0\n'
    w = world(robots)
    t, o = w.truth(3), w.odometry(3)
    assert (t.x_m, t.y_m) == (1.5, 2.5)
    assert t.theta_rad == pytest.approx(math.pi / 2)
    assert (o.x_m, o.y_m, o.theta_rad) == (t.x_m, t.y_m, t.theta_rad)


def test_robot_placed_inside_box_can_drive_out():
    w = world(obstacles=box_face_at(0.1))
    assert w.min_obstacle_clearance(1) == 0.0
    w.set_motors(1, True)
    w.set_command(1, -0.3, 0.0)
    w.step(100)
    assert w.min_obstacle_clearance(1) > 0.0
    assert w.contact_events_robot_obstacle == 1


def test_bad_arguments():
    with pytest.raises(SimError):
        World(scenario(ONE), np.random.default_rng(0), dt_s=0.05)
    w = world()
    with pytest.raises(SimError):
        w.truth(99)
    with pytest.raises(SimError):
        w.sonar_ranges(1, np.array([16]))
    with pytest.raises(SimError):
        w.step(-1)
    assert w.min_obstacle_clearance(1) == math.inf


def test_faster_integration_matches():
    fine = World(scenario(ONE), np.random.default_rng(0), dt_s=0.005)
    fine.set_motors(1, True)
    fine.set_command(1, 0.3, 0.5)
    fine.step(400)
    coarse = world()
    coarse.set_motors(1, True)
    coarse.set_command(1, 0.3, 0.5)
    coarse.step(100)
    a, b = fine.truth(1), coarse.truth(1)
    assert fine.time_ns == coarse.time_ns
    assert math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) < 0.01


def test_fire_sonars_follows_the_arcos_schedule():
    w = world(TWO_FACING)
    fired = [w.fire_sonars() for _ in range(9)]
    assert [f[1][0].tolist() for f in fired] == [[k, k + 8] for k in range(8)] + [[0, 8]]
    assert [f[7][0].tolist() for f in fired] == [[k] for k in range(8)] + [[0]]
    discs, ranges = fired[3][1]
    assert ranges.tolist() == w.sonar_ranges(1, discs).tolist()
    only = w.fire_sonars([7])
    assert list(only) == [7]
    assert only[7][0].tolist() == [1]
    w.reset_sonar_cycle(1)
    assert w.fire_sonars([1])[1][0].tolist() == [0, 8]
    assert w.fire_sonars([]) == {}


def test_sonar_batch_rejects_foreign_disc_indices():
    w = world(TWO_FACING)
    with pytest.raises(SimError, match="robot 7"):
        w.sonar_batch({1: np.array([15]), 7: np.array([8])})
    assert w.sonar_batch({}) == {}


def test_firing_schedule_matches_world_schedule():
    from fleet.sim_robot.sonar import FiringSchedule

    w = world(TWO_FACING)
    dx, at = FiringSchedule(16), FiringSchedule(8)
    for _ in range(10):
        fired = w.fire_sonars()
        assert fired[1][0].tolist() == dx.next().tolist()
        assert fired[7][0].tolist() == at.next().tolist()
    dx.reset()
    assert dx.next().tolist() == [0, 8]
    with pytest.raises(SimError):
        FiringSchedule(0)


def test_vectorized_clearances_match_single_calls():
    circle = "[[obstacles.circles]]\ncenter_m = [0.0, 3.0]\nradius_m = 0.4\n"
    w = world(TWO_FACING, obstacles=box_face_at(4.0) + circle)
    w.set_pose(7, 2.0, 1.0, 0.7)
    clear = w.obstacle_clearances()
    assert clear.tolist() == pytest.approx([w.min_obstacle_clearance(r) for r in (1, 7)])
    seps = w.robot_separations()
    assert seps[0, 1] == pytest.approx(w.robot_separation(1, 7))
    assert seps[1, 0] == seps[0, 1]
    assert math.isinf(seps[0, 0])
    # Circle at 3 m straight left of robot 1 (half width 0.2125): 3 - 0.4 - 0.2125.
    assert clear[0] == pytest.approx(3.0 - 0.4 - 0.2125)


FLEET = (
    '[[robots]]\nid = 1\nmodel = "p3dx"\nstart_m = [0.0, 0.0]\nheading_deg = 10.0\n'
    '[[robots]]\nid = 2\nmodel = "p3at"\nstart_m = [1.2, 0.3]\nheading_deg = 170.0\n'
    '[[robots]]\nid = 3\nmodel = "p3dx"\nstart_m = [0.5, 1.1]\nheading_deg = -80.0\n'
)


def twin_worlds(noise: str) -> tuple[World, World]:
    sc = scenario(FLEET, box_face_at(2.5), noise)
    a, b = World(sc, np.random.default_rng(3)), World(sc, np.random.default_rng(3))
    for w in (a, b):
        for rid in w.ids:
            w.set_motors(rid, True)
    return a, b


def same_numbers(a: World, b: World, tick: int) -> None:
    """Every output of the two worlds, bit for bit (sonar fired at ``tick``)."""
    fired = {rid: np.array([tick % 8]) for rid in a.ids}
    ra, rb = a.sonar_batch(fired), b.sonar_batch(fired)
    assert [ra[r].tobytes() for r in a.ids] == [rb[r].tobytes() for r in b.ids]
    assert [repr(a.truth(r)) for r in a.ids] == [repr(b.truth(r)) for r in b.ids]
    assert [repr(a.odometry(r)) for r in a.ids] == [repr(b.odometry(r)) for r in b.ids]
    assert a.obstacle_clearances().tobytes() == b.obstacle_clearances().tobytes()
    assert a.robot_separations().tobytes() == b.robot_separations().tobytes()
    assert a.contact_pairs() == b.contact_pairs()
    assert a.time_ns == b.time_ns


@pytest.mark.parametrize("noise", ["", NOISY])
@pytest.mark.parametrize("drive", [False, True])
def test_reused_work_changes_no_number(noise: str, drive: bool) -> None:
    # A still fleet reuses its last step, echoes and clearances, and without odometry noise
    # the odometry shares the truth's numbers; the twin is made to compute everything (setting
    # the same poses again counts as a move) and must agree bit for bit, parked or driving.
    a, b = twin_worlds(noise)
    for tick in range(200 if drive else 60):
        if drive and tick % 5 == 0:
            for w in (a, b):
                w.set_command(1, 0.4, 0.3 * math.sin(tick))
                w.set_command(2, 0.3, 0.0)
        for rid in b.ids:
            t = b.truth(rid)
            b.set_pose(rid, t.x_m, t.y_m, t.theta_rad)
        a.step()
        b.step()
        same_numbers(a, b, tick)
    assert a.contact_events_robot_robot == b.contact_events_robot_robot
    assert a.contact_events_robot_obstacle == b.contact_events_robot_obstacle
    # Driving, robots 1 and 2 run into each other (and block): that path is compared too.
    assert (a.contact_events_robot_robot > 0) == drive


def test_parked_fleet_stays_put_and_time_runs() -> None:
    a, _ = twin_worlds("")
    before = [a.truth(r) for r in a.ids]
    first = a.sonar_all()
    a.step(200)
    assert [a.truth(r) for r in a.ids] == before
    assert a.time_s == pytest.approx(4.0)
    again = a.sonar_all()
    assert all(first[r].tolist() == again[r].tolist() for r in a.ids)
    # A new command moves it again.
    a.set_command(1, 0.3, 0.0)
    a.step(10)
    assert a.truth(1).x_m > before[0].x_m
