"""Key expressions follow docs/design.md, "Key space"."""

from fleet.schemas import keys


def test_keys():
    assert keys.pose("lab", 2) == "fleet/lab/robot/2/pose"
    assert keys.cmd_vel("lab", 2) == "fleet/lab/robot/2/cmd_vel"
    assert keys.state("lab", 3) == "fleet/lab/robot/3/state"
    assert keys.consensus("lab", 1) == "fleet/lab/consensus/1"
    assert keys.alive_robot("lab", 1) == "fleet/lab/alive/robot/1"
    assert keys.alive_master("lab") == "fleet/lab/alive/master"
    assert keys.sim_truth("lab") == "fleet/lab/sim/truth"
    assert keys.estop("lab") == "fleet/lab/estop"
    assert keys.all_robots("lab", "pose") == "fleet/lab/robot/*/pose"
    assert keys.robot_id_from_key("fleet/lab/robot/12/pose") == 12
    assert keys.robot_id_from_key("fleet/lab/consensus/4") == 4
    assert keys.robot_id_from_key("fleet/lab/estop") is None
