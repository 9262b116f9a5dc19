"""The ``tocd-bench`` command line.

Every command module of this package adds itself with ``register(app)``;
heavy imports (Hydra, torch, plugins) happen inside the commands, so ``--help`` stays fast.
User errors print one line and exit non-zero; ``--debug`` or ``HYDRA_FULL_ERROR=1``
shows the traceback.
"""

from __future__ import annotations

import os
import sys

import typer
from typer.exceptions import TyperException

from tocd_bench.errors import sigterm_interrupts

from . import (
    calibrate,
    collect,
    link,
    new,
    plugins,
    protocol,
    reproduce,
    run,
    select_sections,
    table,
    train,
)

app = typer.Typer(
    name="tocd-bench",
    help="Benchmark codecs, channels and driving agents in a closed loop over a wireless link.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for module in (run, link, collect, train, table, plugins, protocol, select_sections,
               reproduce, new, calibrate):
    module.register(app)


@app.callback()
def _options(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
) -> None:
    """Handled in :func:`main` before parsing, so that it works anywhere on the line."""



def _debug() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1" or os.environ.get("TOCD_DEBUG") == "1"


def _show_usage_error(exc: TyperException) -> None:
    show = getattr(exc, "show", None)
    if callable(show):
        show()
    else:
        print(f"error: {exc.format_message()}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI in-process; returns the exit code (tests call this)."""
    args = list(sys.argv[1:] if argv is None else argv)
    previous = os.environ.get("TOCD_DEBUG")
    if "--debug" in args:
        args.remove("--debug")
        os.environ["TOCD_DEBUG"] = "1"  # read by jobs, which may run in worker processes
    try:
        with sigterm_interrupts():
            return _main(args)
    finally:
        if previous is None:
            os.environ.pop("TOCD_DEBUG", None)
        else:
            os.environ["TOCD_DEBUG"] = previous


def _main(args: list[str]) -> int:
    try:
        code = app(args=args, prog_name="tocd-bench", standalone_mode=False)
    except SystemExit as exc:
        return int(exc.code or 0)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except typer.Abort:
        return 130
    except TyperException as exc:  # usage errors: typer prints them itself
        _show_usage_error(exc)
        return exc.exit_code
    except Exception as exc:  # the one place that turns errors into one line
        if _debug():
            raise
        from tocd_bench.errors import one_line

        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    return code if isinstance(code, int) else 0
