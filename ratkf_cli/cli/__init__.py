"""The ``ratkf`` command line: a thin layer over the library.

Every command parses its options into a frozen config, calls one library function and
prints the result. :class:`RatkfError` becomes one ``Error: ...`` line and exit status 1;
click's usage errors exit with 2.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from typing import Any

import click

from ratkf_cli import __version__, partials
from ratkf_cli.errors import RatkfError

__all__ = ["main"]


class _Stopped(BaseException):
    """SIGINT or SIGTERM, raised in the main thread so that partial outputs are removed."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum: int, frame: object) -> None:
    # a second signal during the clean-up must not interrupt it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise _Stopped(signum)


class _RedeliverStops:
    """An ``sys.unraisablehook`` that delivers a swallowed stop again.

    A signal handler's exception raised inside a weakref callback, a ``__del__`` or the
    garbage collector cannot propagate: Python prints it ("Exception ignored in ...")
    and goes on, so the run would finish as if never interrupted. The stop is raised
    again 10 ms later by SIGALRM, in the code then running (not in this hook, where it
    would be swallowed too).

    Args:
        hook: the hook for every other unraisable exception.
    """

    def __init__(self, hook: Callable[[Any], Any]) -> None:
        self.hook = hook
        self.alarm_handler: Any = None  # SIGALRM's handler before a stop was re-armed

    def __call__(self, args: Any) -> None:
        if not isinstance(args.exc_value, _Stopped) or not hasattr(signal, "setitimer"):
            self.hook(args)
            return
        signum = args.exc_value.signum

        def raise_again(alarm: int, frame: object) -> None:
            raise _Stopped(signum)

        previous = signal.signal(signal.SIGALRM, raise_again)
        if self.alarm_handler is None:
            self.alarm_handler = previous
        signal.setitimer(signal.ITIMER_REAL, 0.01)

    def disarm(self) -> None:
        """Cancel a stop still on its way and give SIGALRM its handler back."""
        if self.alarm_handler is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.alarm_handler)
            self.alarm_handler = None


#: The commands: name -> ("module:attribute" under ratkf_cli.cli, one-line help). A
#: command's module is imported only when that command runs (or its own ``--help`` is
#: asked for): ``ratkf --help`` lists the commands from this table, and ``ratkf run``
#: does not pay for ``eval`` (scipy.stats), ``paper`` or ``batch``. Registering a
#: command is this one line, nothing else: ``"report": ("report:report", "Help.")`` for
#: the click command ``report`` of ``ratkf_cli/cli/report.py``. (An entry of the earlier
#: form, ``("ratkf_cli.cli.report", "report")``, still works, but ``ratkf --help`` then
#: imports that module for its help.)
COMMANDS: dict[str, tuple[str, str]] = {
    "batch": ("batch:batch", "Run ratkf on every INPUT (files, bag directories or globs)."),
    "convert": ("convert:convert", "Copy LOG (any log ratkf reads) into an MCAP, losslessly."),
    "eval": ("eval:eval_command", "Score a ratkf run OUTPUT against ground truth."),
    "info": ("info:info", "Describe LOG: topics, rates, CameraInfo, tf, what run would use."),
    "layout": ("layout:layout", "Write a Foxglove layout JSON for a ratkf run OUTPUT."),
    "paper": ("paper:paper", "Reproduce the paper's figures and compare every method."),
    "report": ("report:report", "Write plots and an HTML report of a ratkf run OUTPUT."),
    "run": ("run:run", "Track features in LOG, estimate their 3-D positions, write an MCAP."),
    "simulate": ("simulate:simulate", "Simulate a robot log (images, odometry) with truth."),
}


class RatkfGroup(click.Group):
    """A group that turns library errors into one-line ``Error:`` messages.

    Ctrl-C exits with 130 and SIGTERM with 143; in both cases the writers' context
    managers have removed their ``.partial`` files before the exit. The commands of
    :data:`COMMANDS` are imported on first use.
    """

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS))

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list of ``ratkf --help``, without importing any command's module."""
        rows = []
        for name in self.list_commands(ctx):
            if name in self.commands:
                command = self.commands[name]
                if command.hidden:
                    continue
                rows.append((name, command.get_short_help_str(formatter.width)))
            elif ":" in COMMANDS[name][0]:
                rows.append((name, COMMANDS[name][1]))
            else:  # an old-style ("ratkf_cli.cli.x", "attr") entry: its help needs the import
                imported = self.get_command(ctx, name)
                if imported is not None and not imported.hidden:
                    rows.append((name, imported.get_short_help_str(formatter.width)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            where, second = COMMANDS[cmd_name]
            if ":" in where:
                module_name, attribute = where.split(":")
                module_name = f"ratkf_cli.cli.{module_name}"
            else:  # ("ratkf_cli.cli.x", "attr"), the table's earlier form
                module_name, attribute = where, second
            command = getattr(importlib.import_module(module_name), attribute)
            self.add_command(command, cmd_name)
        return super().get_command(ctx, cmd_name)

    def invoke(self, ctx: click.Context) -> Any:
        in_main_thread = threading.current_thread() is threading.main_thread()
        handled = (signal.SIGINT, signal.SIGTERM)
        previous = {s: signal.getsignal(s) for s in handled} if in_main_thread else {}
        for s in previous:
            signal.signal(s, _raise_stopped)
        unraisable_hook = sys.unraisablehook
        redeliver = _RedeliverStops(unraisable_hook)
        if in_main_thread:
            sys.unraisablehook = redeliver
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return super().invoke(ctx)
        except RatkfError as err:
            raise click.ClickException(" ".join(str(err).split())) from err
        except (_Stopped, KeyboardInterrupt) as err:
            # the writers' with-blocks removed their partial files; this removes those a
            # signal caught outside any with-block (being created, being renamed)
            partials.remove_all()
            signum = err.signum if isinstance(err, _Stopped) else signal.SIGINT
            name = signal.Signals(signum).name
            click.echo(f"Error: interrupted ({name}); unfinished outputs removed", err=True)
            ctx.exit(128 + signum)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            if in_main_thread:
                sys.unraisablehook = unraisable_hook
                redeliver.disarm()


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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
