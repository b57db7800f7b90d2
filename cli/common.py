"""What every command shares: turning InputError into one line and exit status 2."""
from __future__ import annotations

import functools
import importlib
import os
import sys

import click

from occlu.core.errors import InputError


def user_errors(fn):
    """Decorator: an InputError (or a user-visible OSError) becomes one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(2)
        except (FileNotFoundError, IsADirectoryError, PermissionError) as err:
            click.echo(f"error: {err.filename}: {err.strerror}", err=True)
            sys.exit(2)

    return wrapper


quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bars.")


force_option = click.option("--force", is_flag=True, help="Replace output files that already exist.")


def refuse_overwrite(force: bool, *paths, option: str = "--out") -> None:
    """Nothing the user had is overwritten silently: an existing output file is an error unless ``--force``."""
    for p in paths:
        if p is not None and os.path.exists(p) and not force:
            raise InputError(p, option, "exists; pass --force to replace it")


def refuse_nonempty_dir(force: bool, folder, option: str = "--out") -> None:
    """For commands writing many files into a folder: an existing non-empty folder needs ``--force``."""
    if folder is not None and os.path.isdir(folder) and os.listdir(folder) and not force:
        raise InputError(folder, option, "folder exists and is not empty; pass --force to write into it")


class LazyGroup(click.Group):
    """A click group whose subcommands live in other modules (``commands``: name -> "module:attribute") and are
    imported only when used, so ``--help`` stays fast. With ``default`` set, a first argument that is not a command
    name or an option goes to that command (``mocap-solve in.c3d out.bvh`` = ``mocap-solve solve in.c3d out.bvh``)."""

    def __init__(self, *args, commands: dict[str, str] | None = None, default: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = commands if commands is not None else {}  # the registry itself, not a copy
        self.default_command = default

    def list_commands(self, ctx):
        return sorted(self.lazy_commands)

    def get_command(self, ctx, name):
        target = self.lazy_commands.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)

    def resolve_command(self, ctx, args):
        if (self.default_command and args and not args[0].startswith("-") and args[0] not in self.lazy_commands
                and self.default_command in self.lazy_commands):
            args = [self.default_command, *args]
        return super().resolve_command(ctx, args)


class ListOption(click.Option):
    """A repeatable option that also takes every following word up to the next option, so a shell-expanded glob
    works: ``--motions data/*.bvh`` is ``--motions data/a.bvh --motions data/b.bvh ...``."""

    def __init__(self, *args, **kwargs):
        kwargs["multiple"] = True
        super().__init__(*args, **kwargs)

    def add_to_parser(self, parser, ctx):
        super().add_to_parser(parser, ctx)
        for name in self.opts:
            table = parser._long_opt if name.startswith("--") else parser._short_opt
            opt = table.get(name)
            if opt is None or getattr(opt, "_takes_list", False):
                continue
            single = opt.process

            def process(value, state, single=single):
                single(value, state)
                while state.rargs and not state.rargs[0].startswith("-"):
                    single(state.rargs.pop(0), state)

            opt.process = process
            opt._takes_list = True
