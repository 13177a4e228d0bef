"""The ``pcavoid`` command group: its help, ``--version`` and ``--debug``, and its commands.

Each command is a module of its own (``info_cmd``, ``replay_cmd``, ...) that imports only
:mod:`pcavoid_cli.common` and the option modules, never this one: this module only puts them in
the group. The library is imported when a command runs, not when ``--help`` is shown.
"""

from __future__ import annotations

import click

from pcavoid._version import __version__
from pcavoid_cli.common import EXIT_CODES_HELP, debug_option
from pcavoid_cli.figures_cmd import figures
from pcavoid_cli.info_cmd import info
from pcavoid_cli.map_cmd import map_log
from pcavoid_cli.messages import Commands
from pcavoid_cli.replay_cmd import replay
from pcavoid_cli.report_cmd import report
from pcavoid_cli.simulate_cmd import simulate
from pcavoid_cli.sweep_cmd import sweep


@click.group(cls=Commands, epilog=EXIT_CODES_HELP, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pcavoid")
@debug_option
def main() -> None:
    """Replay recorded range scans through the probabilistic-clearance obstacle avoider.

    Reads sensor_msgs/LaserScan from MCAP files, ROS 1 bags and ROS 2 bag folders (sqlite3 or
    MCAP storage); evaluates every kernel and parameter combination on every frame.
    """


for _command in (info, replay, figures, report, sweep, simulate, map_log):
    main.add_command(_command)
