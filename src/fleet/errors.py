"""The root of every error the fleet's packages raise on purpose.

Each package keeps one error class of its own (``fleet.schemas.errors.SchemaError``,
``fleet.control.errors.ControlError``, ``fleet.bus.BusError``, ...), and each derives from
:class:`FleetError`, so that the command line (``fleet.cli.main``) catches them all in one place
and prints one line, ``fleet <subcommand>: <message>``, instead of a traceback.

This module imports nothing from the packages: every package may import it.
"""

__all__ = ["FleetError"]


class FleetError(Exception):
    """An expected failure (bad file, bad option, unreachable robot, ...); the text says why.

    A ``FleetError`` is something a user can act on: its message names the file, option, robot or
    link concerned. Programming errors stay ordinary exceptions and keep their tracebacks.
    """
