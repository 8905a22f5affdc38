"""Running scenarios end to end: in one process (``--inproc``) or as the distributed system.

This package sits on top of every other one: it may import ``sim_robot``, ``agent`` and
``master`` code (the distributed launcher only starts them as separate processes).
"""

from fleet.runner.errors import RunError
from fleet.runner.inproc import run_inproc
from fleet.runner.report import Outcome, RunRecorder, write_outputs

__all__ = ["Outcome", "RunError", "RunRecorder", "run_inproc", "write_outputs"]
