"""The ``ratkf`` command line: a thin layer over the library.

Every command parses its options into a frozen config, calls one library function and
prints the result. :class:`RatkfError` becomes one ``Error: ...`` line and exit status 1;
click's usage errors exit with 2.
"""

from __future__ import annotations

import signal
import sys
import threading
import warnings
from typing import Any

import click

from ratkf_cli import __version__
from ratkf_cli.errors import RatkfError

__all__ = ["main"]


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that partial outputs are cleaned up."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise _Terminated


class RatkfGroup(click.Group):
    """A group that turns library errors into one-line ``Error:`` messages.

    Ctrl-C exits with 130 and SIGTERM with 143; in both cases the writers' context
    managers have removed their ``.partial`` files before the exit.
    """

    def invoke(self, ctx: click.Context) -> Any:
        previous = signal.getsignal(signal.SIGTERM)
        in_main_thread = threading.current_thread() is threading.main_thread()
        if in_main_thread:
            signal.signal(signal.SIGTERM, _raise_terminated)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return super().invoke(ctx)
        except RatkfError as err:
            raise click.ClickException(" ".join(str(err).split())) from err
        except KeyboardInterrupt:
            click.echo("Error: interrupted (SIGINT); no output written", err=True)
            ctx.exit(128 + signal.SIGINT)
        except _Terminated:
            click.echo("Error: terminated (SIGTERM); no output written", err=True)
            ctx.exit(128 + signal.SIGTERM)
        finally:
            if in_main_thread:
                signal.signal(signal.SIGTERM, previous)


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
    from ratkf_cli.cli.convert import convert
    from ratkf_cli.cli.eval import eval_command
    from ratkf_cli.cli.info import info
    from ratkf_cli.cli.paper import paper
    from ratkf_cli.cli.run import run
    from ratkf_cli.cli.simulate import simulate

    main.add_command(run)
    main.add_command(info)
    main.add_command(simulate)
    main.add_command(batch)
    main.add_command(paper)
    main.add_command(eval_command)
    main.add_command(convert)


_register()

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
