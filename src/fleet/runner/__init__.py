"""Running scenarios end to end: in one process (``--inproc``) or as the distributed system.

This package sits on top of every other one: it may import ``sim_robot``, ``agent`` and
``master`` code (the distributed launcher only starts them as separate processes). Modules:
``inproc`` (lockstep runs), ``launch`` and ``processes`` (the distributed run), ``report`` and
``figures`` (outputs), ``netns`` (a robot laptop in its own network namespace). Benchmarks
built on these runs live in :mod:`fleet.bench`. The package itself only
exports its error class, so that importing it stays cheap for the other processes' CLI.
"""

from fleet.runner.errors import RunError

__all__ = ["RunError"]
