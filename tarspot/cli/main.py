"""The ``tarspot`` click group: global options, lazy command loading and error -> exit code.

Exit codes: 0 success; 1 internal error (a bug: rerun with ``-v`` for the traceback); 2 bad input
(unreadable or malformed file, bad option, missing data, existing output without ``--overwrite``);
3 a simulated flight diverged; 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import importlib
import logging
import sys
import traceback
from typing import Any

import click

from tarspot import __version__
from tarspot.errors import EXIT_INTERNAL, EXIT_INTERRUPTED, TarspotError

#: command name -> (module, one-line help). Modules are imported only when the command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": ("tarspot.cli.analyze", "Map suspect plants and report flight quality from video + log."),
    "info": ("tarspot.cli.info", "Describe a flight log or a video (streams, rates, GPS, time span)."),
    "sync": ("tarspot.cli.sync", "Time-align a video to a flight log and write a pose per frame."),
    "segment": ("tarspot.cli.segment", "Segment dry leaves in images or video frames (4 colour spaces)."),
    "calibrate": ("tarspot.cli.calibrate", "Fit colour thresholds from labelled pixels."),
    "simulate": ("tarspot.cli.simulate", "Simulate a survey flight: logs, truth, and GoPro-like video."),
    "batch": ("tarspot.cli.batch", "Analyze many flights on Dask (laptop or cluster)."),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use, so ``tarspot --help`` stays fast."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module_name, short = COMMANDS[cmd_name]
        # For the group's --help listing we only need the short help: avoid importing.
        if ctx.resilient_parsing or (ctx.params.get("_listing") is True):
            return click.Command(cmd_name, help=short, short_help=short)
        module = importlib.import_module(module_name)
        cmd: click.Command = module.command
        _add_verbosity_options(cmd)
        return cmd

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, short) for name, (_, short) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


class Verbosity:
    """Global verbosity, stored on the click context object."""

    def __init__(self, verbose: int, quiet: bool) -> None:
        self.verbose = verbose
        self.quiet = quiet
        self.handler: logging.Handler | None = None

    @property
    def progress(self) -> bool:
        return not self.quiet

    def level(self) -> int:
        if self.quiet:
            return logging.ERROR
        if self.verbose >= 2:
            return logging.DEBUG
        if self.verbose == 1:
            return logging.INFO
        return logging.WARNING

    def apply(self) -> None:
        """Push the current level to the command's log handler."""
        if self.handler is not None:
            lvl = self.level()
            self.handler.setLevel(lvl)
            logger = logging.getLogger("tarspot")
            logger.setLevel(min(lvl, logger.level or lvl))


def _set_quiet(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    if value:
        v = verbosity(ctx)
        v.quiet = True
        v.apply()


def _set_verbose(ctx: click.Context, _param: click.Parameter, value: int) -> None:
    if value:
        v = verbosity(ctx)
        v.verbose += value
        v.apply()


def _add_verbosity_options(cmd: click.Command) -> None:
    """Accept ``-q``/``-v`` after the command name too (``tarspot analyze ... -q``)."""
    names = {opt for p in cmd.params for opt in getattr(p, "opts", [])}
    if "-q" not in names and "--quiet" not in names:
        cmd.params.append(
            click.Option(
                ["-q", "--quiet"],
                is_flag=True,
                expose_value=False,
                callback=_set_quiet,
                help="No progress or info on stderr (same as tarspot -q).",
            )
        )
    if "-v" not in names and "--verbose" not in names:
        cmd.params.append(
            click.Option(
                ["-v", "--verbose"],
                count=True,
                expose_value=False,
                callback=_set_verbose,
                help="More detail on stderr; -v shows tracebacks (same as tarspot -v).",
            )
        )


@click.group(
    cls=LazyGroup,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
    epilog="Example: tarspot analyze sample_data/flight.mp4 sample_data/flight.log",
)
@click.version_option(__version__, "--version", prog_name="tarspot")
@click.option("-v", "--verbose", count=True, help="More detail on stderr; -v shows tracebacks.")
@click.option("-q", "--quiet", is_flag=True, help="No progress or info on stderr (errors only).")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """tarspot: offline crop-survey analysis of GoPro video and Pixhawk flight logs.

    Finds dry maize leaves (the visible symptom of the tar spot complex) with MATLAB-exact colour
    thresholds, georeferences them from the autopilot log, and reports how good the flight was.
    """
    v = ctx.obj = Verbosity(verbose, quiet)
    v.handler = _configure_logging(ctx, v.level())


class _StderrProxy:
    """Resolve ``sys.stderr`` at write time (it may be replaced, e.g. by test runners)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def _configure_logging(ctx: click.Context, level: int) -> logging.Handler:
    """Log tarspot's messages to stderr at ``level`` for this command only.

    Only the ``tarspot`` logger is touched (never the root logger), and the previous state is
    restored when the command ends, so running commands in-process (tests, notebooks) leaves
    logging as it was.
    """
    logger = logging.getLogger("tarspot")
    handler = logging.StreamHandler(_StderrProxy())  # type: ignore[arg-type]
    handler.setFormatter(logging.Formatter("tarspot: %(levelname)s: %(message)s"))
    handler.setLevel(level)
    saved = (logger.level, logger.propagate)
    logger.addHandler(handler)
    logger.setLevel(min(level, logger.getEffectiveLevel()) if logger.level else level)
    logger.propagate = False
    noisy_saved = []
    for name in ("numba", "distributed", "asyncio", "tornado", "PIL", "matplotlib"):
        lg = logging.getLogger(name)
        noisy_saved.append((lg, lg.level))
        lg.setLevel(max(level, logging.WARNING))

    def restore() -> None:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]
        for lg, lvl in noisy_saved:
            lg.setLevel(lvl)

    ctx.call_on_close(restore)
    return handler


def verbosity(ctx: click.Context | None = None) -> Verbosity:
    """The global :class:`Verbosity` of the running command."""
    ctx = ctx or click.get_current_context()
    obj = ctx.find_root().obj
    return obj if isinstance(obj, Verbosity) else Verbosity(0, False)


def _wants_traceback(argv: list[str]) -> bool:
    for a in argv:
        if a == "--":
            break
        if a in ("-v", "--verbose") or (a.startswith("-v") and set(a[1:]) == {"v"}):
            return True
    return False


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``tarspot`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        rv: Any = cli.main(args=args, prog_name="tarspot", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
    except click.exceptions.Exit as e:
        code = e.exit_code
    except click.UsageError as e:
        # One line, like every other user error, with where to look for the right usage.
        where = f"tarspot {e.ctx.command_path.split(' ', 1)[1]}" if e.ctx and " " in e.ctx.command_path else "tarspot"
        msg = " ".join(e.format_message().split())
        click.echo(f"tarspot: error: {msg} (see '{where} --help')", err=True)
        code = e.exit_code
    except click.ClickException as e:
        click.echo(f"tarspot: error: {' '.join(e.format_message().split())}", err=True)
        code = e.exit_code
    except click.exceptions.Abort:
        click.echo("tarspot: aborted", err=True)
        code = EXIT_INTERRUPTED
    except KeyboardInterrupt:
        click.echo("tarspot: interrupted (outputs already written are complete)", err=True)
        code = EXIT_INTERRUPTED
    except TarspotError as e:
        if _wants_traceback(args):
            traceback.print_exc()
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        click.echo(f"tarspot: error: {msg}", err=True)
        code = e.exit_code
    except BrokenPipeError:
        code = 0
    except Exception as e:  # a bug
        if _wants_traceback(args):
            traceback.print_exc()
        click.echo(
            f"tarspot: internal error: {type(e).__name__}: {e} "
            "(please report it; rerun with -v for the traceback)",
            err=True,
        )
        code = EXIT_INTERNAL
    sys.exit(code)
