"""``fleet bench sim`` as a stand-alone script: ``python benches/bench_sim.py [--json]``.

A thin runner; the timing core is :mod:`fleet.sim_robot.bench` (importable from the installed
package, which is what ``fleet bench sim`` calls).
"""

from __future__ import annotations

import sys

from fleet.sim_robot.bench import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
