"""The ``ratkf`` command line: a thin layer over the library.

Every command parses its options into a frozen config, calls one library function and
prints the result. :class:`RatkfError` becomes one ``Error: ...`` line and exit status 1;
click's usage errors exit with 2.
"""

from __future__ import annotations

import signal
import sys
import warnings
from typing import Any

import click

from ratkf_cli import __version__
from ratkf_cli.errors import RatkfError

__all__ = ["main"]


class RatkfGroup(click.Group):
    """A group that turns library errors into one-line ``Error:`` messages."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return super().invoke(ctx)
        except RatkfError as err:
            raise click.ClickException(" ".join(str(err).split())) from err
        except KeyboardInterrupt:
            click.echo("Error: interrupted", err=True)
            ctx.exit(128 + signal.SIGINT)


@click.group(cls=RatkfGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="ratkf")
def main() -> None:
    """Landmark estimation from robot logs with the rational Kalman correction.

    ratkf replays a log (MCAP, ROS 1 bag or ROS 2 bag) of camera images and odometry,
    tracks image features, estimates each feature's 3-D position with its own Kalman
    filter using the rational gain correction of Feraud et al. (FUSION 2011), and writes
    an MCAP with points, covariances and divergence diagnostics for Foxglove.

    \b
    Examples:
      ratkf simulate corridor.mcap
      ratkf info corridor.mcap
      ratkf run corridor.mcap -o out.mcap --method ekf --method rational
    """


def _register() -> None:
    from ratkf_cli.cli.batch import batch
    from ratkf_cli.cli.info import info
    from ratkf_cli.cli.run import run
    from ratkf_cli.cli.simulate import simulate

    main.add_command(run)
    main.add_command(info)
    main.add_command(simulate)
    main.add_command(batch)


_register()

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
