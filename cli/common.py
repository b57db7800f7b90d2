"""What every command shares: turning InputError into one line and exit status 2."""
from __future__ import annotations

import functools
import sys

import click

from occlu.errors import InputError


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
