"""The simulated physical world and the ARCOS robot server that exposes it.

``world`` (pure numpy, no I/O) holds unicycle robots, obstacles, sonar, contacts and odometry;
``server`` serves each simulated robot as a Pioneer running ARCOS on TCP (MobileSim convention:
ports 8101, 8102, ...) and publishes ground truth on Zenoh; ``commands`` is ``fleet sim``.
Layering: imports ``fleet.schemas``, ``fleet.control.models`` and ``fleet.bus`` only,
never ``fleet.agent`` or ``fleet.master``.
"""

from fleet.sim_robot.errors import SimError
from fleet.sim_robot.sonar import FiringSchedule
from fleet.sim_robot.world import RobotState, World

__all__ = ["FiringSchedule", "RobotState", "SimError", "World"]
