"""The credentials a Zenoh session authenticates with (Zenoh's user/password authentication).

They never travel on a command line: a spawned agent reads them from its standard input, an
agent started by hand from a file only its user can read (`save` writes it with mode 0600).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str

    @classmethod
    def new(cls, user: str) -> Credentials:
        """`user` with a fresh random password."""
        return cls(user, secrets.token_urlsafe(24))

    def to_json(self) -> str:
        return json.dumps({"user": self.user, "password": self.password})

    @classmethod
    def from_json(cls, text: str) -> Credentials:
        """ValueError when `text` is not a credentials object."""
        try:
            data = json.loads(text)
            user, password = data["user"], data["password"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"not a credentials file ({exc!r})") from None
        if not (isinstance(user, str) and isinstance(password, str) and user and password):
            raise ValueError("credentials need a non-empty user and password")
        return cls(user, password)

    def save(self, path: Path) -> Path:
        """Write to `path`, readable by its owner only (whole or not at all: a reader that
        sees the file sees all of it)."""
        part = path.with_name(path.name + ".part")
        fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(self.to_json() + "\n")
        os.chmod(part, 0o600)
        os.replace(part, path)
        return path

    @classmethod
    def load(cls, source: Path | TextIO) -> Credentials:
        """From a file, or a stream such as standard input (one JSON line)."""
        text = source.read_text() if isinstance(source, Path) else source.readline()
        return cls.from_json(text)
