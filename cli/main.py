"""The ``warpvh`` command group: sets up logging and the context, nothing else (commands live in their files)."""

from __future__ import annotations

import errno
import logging
import sys
import warnings

import click
from warpvh.cli.demo import demo
from warpvh.cli.gen import gen
from warpvh.cli.histogram import histogram
from warpvh.cli.info import info
from warpvh.cli.merge import merge
from warpvh.cli.optimize import optimize
from warpvh.cli.options import quiet_opt, verbose_opt
from warpvh.cli.render import render


class _ClickHandler(logging.Handler):
    """Log records to the current stderr (looked up at each record, so test runners can swap it)."""

    def emit(self, record):
        try:
            click.echo(self.format(record), err=True)
        except Exception:  # never let logging break a command
            self.handleError(record)


def _warning_logger():
    """A `warnings.showwarning` that logs library warnings (e.g. what a ParaView preset cannot hold) as one
    ``warpvh:`` line, not Python's two, and each text once per command (a render and a histogram of one scene
    raise the same warning from two call sites)."""
    seen = set()

    def log(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        if text not in seen:
            seen.add(text)
            logging.getLogger("warpvh").warning(text)

    return log


#: click's "no arguments: show the help" (a usage error whose message is the help text; click >= 8.2).
_NO_ARGS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())


class _OneLineErrors(click.Group):
    """The group, with usage errors on one line: click prints the command's usage line and a help hint before a
    usage error's message (four lines in all); here the hint ends the message's line. Other errors as click's."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        code = 0
        try:
            code = super().main(args, prog_name, complete_var, False, **extra)  # an explicit exit's code, or None
        except _NO_ARGS_HELP as e:  # bare `warpvh`: the help, exit 2 (click's)
            e.show()
            code = e.exit_code
        except click.UsageError as e:
            where = f" ('{e.ctx.command_path} -h' for help)" if e.ctx is not None else ""
            click.echo(f"Error: {e.format_message()}{where}", err=True)
            code = e.exit_code
        except click.ClickException as e:
            e.show()
            code = e.exit_code
        except click.Abort:
            click.echo("Aborted!", err=True)
            code = 1
        except OSError as e:  # a closed pipe (``warpvh info x | head``) ends quietly, as in click
            if e.errno != errno.EPIPE:
                raise
            code = 1
        sys.exit(code if isinstance(code, int) else 0)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("warpvh")
    except PackageNotFoundError:  # running from a source tree
        return "unknown"


@click.group(cls=_OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]})
@verbose_opt
@quiet_opt
@click.version_option(version=_version(), prog_name="warpvh", message="%(prog)s %(version)s")
@click.pass_context
def cli(ctx, verbose, quiet):
    """Visibility histograms for volume rendering (Correa & Ma 2011) in NVIDIA Warp kernels.

    Read a volume, render it, compute how visible each data value is from a viewpoint, plot it.
    Run `warpvh demo` for a tour on a built-in phantom.
    """
    verbosity = verbose - quiet
    level = logging.DEBUG if verbosity >= 2 else logging.INFO if verbosity == 1 else logging.WARNING
    if verbosity < 0:
        level = logging.ERROR
    logger = logging.getLogger("warpvh")
    logger.setLevel(level)
    if not any(isinstance(h, _ClickHandler) for h in logger.handlers):
        handler = _ClickHandler()
        handler.setFormatter(logging.Formatter("warpvh: %(message)s"))
        logger.addHandler(handler)
        logger.propagate = False
    ctx.with_resource(warnings.catch_warnings())  # restored when the command ends
    warnings.showwarning = _warning_logger()
    ctx.obj = {"verbosity": verbosity}


cli.add_command(info)
cli.add_command(render)
cli.add_command(histogram)
cli.add_command(gen)
cli.add_command(demo)
cli.add_command(merge)
cli.add_command(optimize)

if __name__ == "__main__":  # python -m warpvh.cli.main, as the console script
    cli()
