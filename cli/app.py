"""The `prism-data` typer application and the error policy shared by every command.

Each command group lives in its own module under `prism.cli.data` and registers itself on
`app` with `@app.command()`. Commands stay thin: parse options, call a library function, and let
the group turn a PrismError into one line on stderr and exit code 2 (also under typer's
CliRunner, so in-process tests see exactly what a user sees).

The same policy covers what click itself rejects (a wrong type, a value out of range, a missing
or unknown option: one `error:` line naming the option, exit 2, instead of a usage box) and
what the operating system refuses (a file where a folder is needed, a full disk: one `error:`
line naming the path, exit 1). Single-command programs (`prism-train`, `prism-demo`) get it
with `@app.command(cls=PrismCommand)`.
"""

from __future__ import annotations

import errno
import gc
import os
from typing import NoReturn

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from prism.core.errors import InputError, PrismError

try:  # typer >= 0.20 vendors click; older releases use click itself
    from typer._click.exceptions import UsageError
except ImportError:  # pragma: no cover - depends on the installed typer
    from click.exceptions import UsageError
try:
    from typer._click.exceptions import NoArgsIsHelpError
except ImportError:  # pragma: no cover - click < 8.2 shows the help without an exception
    NoArgsIsHelpError = ()  # type: ignore[assignment,misc]

#: Exit code for bad input reported as one line (typer/click use 2 for usage errors too).
EXIT_BAD_INPUT = 2
#: Exit code when the system refused (a file system error): the input may be fine.
EXIT_FAILED = 1


def error_message(exc: BaseException) -> str:
    """The message of `exc` as one line.

    An error raised inside a DataLoader worker reaches the main process re-raised by torch with
    the worker's whole traceback in its message; its last line is the original message. Any
    other multi-line message is joined into one line.
    """
    text = str(exc)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if len(lines) <= 1:
        return text
    if "Original Traceback" in text:
        last = lines[-1]
        name = f"{type(exc).__module__}.{type(exc).__qualname__}: "
        return last[len(name):] if last.startswith(name) else last
    return " ".join(lines)


def _release_frames(exc: BaseException) -> None:
    """Drop the tracebacks of `exc` and its causes, so the failed work's frames can be freed.

    They may hold a DataLoader's worker processes, which must shut down before the error line
    is printed, not at interpreter exit (where multiprocessing then warns about leaked
    semaphores after the error line).
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        exc.__traceback__ = None
        exc = exc.__cause__ or exc.__context__


def _usage_error(exc: UsageError) -> NoReturn:
    ctx = getattr(exc, "ctx", None)
    hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
    typer.echo(f"error: {exc.format_message()}{hint}", err=True)
    # typer vendors its own click: only its Exit is recognised as a clean exit.
    raise typer.Exit(EXIT_BAD_INPUT) from None


def _os_error(exc: OSError) -> NoReturn:
    where = f"{exc.filename}" if exc.filename is not None else ""
    if exc.filename2 is not None:
        where += f" -> {exc.filename2}"
    what = exc.strerror or str(exc)
    typer.echo(f"error: {where}: {what}" if where else f"error: {what}", err=True)
    raise typer.Exit(EXIT_FAILED) from None


#: The order `--help` lists sub-commands in: the order they are run in (prism-data, then
#: prism-eval); others follow in the order they were registered.
COMMAND_ORDER = ("synth", "ingest", "maps", "stats", "sample", "inspect", "export",
                 "predict", "run", "depth", "traj", "compare")


def _no_type(ctx) -> None:  # noqa: ARG001  (typer's signature)
    """An argument's type display, switched off (see _OneLineErrors)."""
    return None


class _OneLineErrors:
    """Bad input and refused file operations as one `error:` line; bugs keep their traceback.

    `--help` shows no value-type column: typer >= 0.20 marks every option `<bool>`, `<str>`,
    `<path>` there (flags included), which only repeats what each option's help says and takes
    a third of the table's width. An empty metavar hides it on an option (ranges such as
    `[x>=1]` still show); an argument, whose metavar names it in the usage line, has its type
    display switched off instead, unless it lists the argument's choices.
    """

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for param in params:
            if isinstance(param, TyperOption) and param.metavar is None:
                param.metavar = ""
            elif isinstance(param, TyperArgument) and not getattr(param.type_descriptor, "is_choice", False):
                param.display_type_rich = _no_type
        return params

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except NoArgsIsHelpError:
            raise  # `prism-data` alone prints the help
        except UsageError as exc:
            _usage_error(exc)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except PrismError as exc:
            message = error_message(exc)
            _release_frames(exc)
        except NoArgsIsHelpError:
            raise
        except UsageError as exc:  # a sub-command's options, parsed inside the group's invoke
            _usage_error(exc)
        except OSError as exc:
            if exc.errno == errno.EPIPE:  # `prism-data inspect ... | head`: typer exits quietly
                raise
            _os_error(exc)
        gc.collect()  # see _release_frames
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT)


class PrismGroup(_OneLineErrors, TyperGroup):
    """A typer group with prism's error policy (PrismError and usage errors: exit 2), listing
    its sub-commands in `COMMAND_ORDER`."""

    def list_commands(self, ctx) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: (COMMAND_ORDER.index(n) if n in COMMAND_ORDER else len(COMMAND_ORDER),
                                            names.index(n)))


class PrismCommand(_OneLineErrors, TyperCommand):
    """A single typer command with prism's error policy (`@app.command(cls=PrismCommand)`)."""


class _PrismTyper(typer.Typer):
    """A typer app whose sub-commands are PrismCommands (their `--help` as the group's)."""

    def command(self, name=None, *, cls=None, **kwargs):
        return super().command(name, cls=cls or PrismCommand, **kwargs)


def make_app(name: str, help_text: str) -> typer.Typer:
    """A typer app with prism's error policy, for prism-data, prism-train and prism-eval."""
    application = _PrismTyper(
        name=name,
        help=help_text,
        cls=PrismGroup,
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )

    # A callback keeps the app a group of sub-commands even while it has only one command.
    @application.callback()
    def _group() -> None:
        pass

    return application


app = make_app(
    "prism-data",
    "Turn raw endoscopy video into PRISM training data: synth, ingest, maps, stats, sample, inspect, export.",
)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    """Print one error line to stderr and exit with `code` (never returns)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def resolve_workers(workers: int) -> int:
    """A `--workers` option's value as a process count: 0 means one per CPU core."""
    if workers < 0:
        raise InputError("--workers", f"expected 0 (one per core) or more, got {workers}")
    return workers or (os.cpu_count() or 1)
