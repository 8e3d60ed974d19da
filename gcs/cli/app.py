"""The ``gcs`` typer app: every command registered from its own module, and the entry point.

Exit codes: 0 success, 1 the mission failed (a vehicle did not arrive, a collision),
2 bad input (a malformed file, a wrong connection string).
"""

from __future__ import annotations

import signal
import sys
from typing import Any

import typer
import typer.core

from gcs.cli import (
    demo,
    evaluate,
    fly,
    priorities,
    report,
    scenario,
    signing,
    simulate,
    tune,
    upload,
)

_option_type = typer.core.TyperOption.display_type_rich


def _flag_type(self: typer.core.TyperOption, ctx: Any) -> str | None:
    """No type after a plain flag in help (typer 0.2x prints ``--json <bool>``, which reads
    as if a value were expected)."""
    if self.is_flag and not self.count:
        return None
    return _option_type(self, ctx)


typer.core.TyperOption.display_type_rich = _flag_type  # type: ignore[method-assign]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Swarm GCS: fly a MAVLink swarm with the priority flocking law.",
)
app.command()(simulate.simulate)
app.command()(report.report)
app.command()(upload.upload)
app.command()(fly.fly)
app.command()(demo.demo)
app.command()(evaluate.evaluate)
app.command()(tune.tune)

scenario_app = typer.Typer(no_args_is_help=True, help="Create scenario files.")
scenario_app.command("random")(scenario.scenario_random)
app.add_typer(scenario_app, name="scenario")

signing_app = typer.Typer(no_args_is_help=True, help="MAVLink 2 signing keys of vehicles.")
signing_app.command("setup")(signing.signing_setup)
app.add_typer(signing_app, name="signing")

priorities_app = typer.Typer(no_args_is_help=True, help="Priority files of a running flight.")
priorities_app.command("reload")(priorities.priorities_reload)
app.add_typer(priorities_app, name="priorities")


def main() -> None:
    """Console-script entry point: a usage error (bad option value, unknown option) is one
    line on stderr and exit code 2, like every other bad input; not click's framed box."""
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C is KeyboardInterrupt again
    try:
        code = app(standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):  # KeyboardInterrupt: while typer builds commands
        raise SystemExit(130) from None
    except Exception as exc:
        # typer's (vendored click) usage errors carry exit_code 2 and format_message()
        if getattr(exc, "exit_code", None) != 2 or not hasattr(exc, "format_message"):
            raise
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:  # bare `gcs`: help
            print(ctx.get_help(), file=sys.stderr)
            raise SystemExit(2) from None
        command = ctx.command_path if ctx is not None else "gcs"
        print(f"error: {command}: {' '.join(str(exc.format_message()).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
