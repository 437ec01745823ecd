"""The errors every layer raises, and the exit codes they map to. Imports nothing of pbf.

- SceneError: a scene that cannot be simulated (one line naming the file, the key and what was
  expected); the commands turn it into BadInput.
- BadInput (exit 2) and RunFailed (exit 1): click exceptions, so a command, or a library
  function a command calls, can end the run with one line and the right exit code.
"""

from __future__ import annotations

import click


class SceneError(ValueError):
    """A scene that cannot be simulated: one line naming the file, the key and what was expected."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key, self.message = source, key, message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")


class BadInput(click.ClickException):
    """Bad input: a scene, an option, a folder in use or holding another scene (exit 2)."""

    exit_code = 2


class RunFailed(click.ClickException):
    """A runtime failure: a blow-up, a full disk, an unwritable folder (exit 1)."""

    exit_code = 1
