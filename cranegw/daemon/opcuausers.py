"""The OPC UA server's users: a file of `name:scrypt$N$r$p$SALT$HASH` lines (hex salt and hash), the password
stored only as its scrypt hash; `cranegw opcua-passwd FILE USER` writes a line.

Checking a password costs one scrypt (about 16 MiB and some tens of ms): a guesser pays for every try.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
from pathlib import Path

SCRYPT_N, SCRYPT_R, SCRYPT_P = 2 ** 14, 8, 1
SALT_BYTES, HASH_BYTES = 16, 32
USER_NAME = re.compile(r"[A-Za-z0-9_.@-]{1,64}")
_LINE = re.compile(r"(?P<name>[^:]+):scrypt\$(?P<n>\d+)\$(?P<r>\d+)\$(?P<p>\d+)\$"
                   r"(?P<salt>[0-9a-f]+)\$(?P<hash>[0-9a-f]+)")


class UsersFileError(ValueError):
    """A users file that cannot be read or has a line that is not a user's."""


def hash_password(password: str, salt: bytes | None = None) -> str:
    """The stored form of `password`: `scrypt$N$r$p$SALT$HASH`."""
    salt = os.urandom(SALT_BYTES) if salt is None else salt
    digest = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=HASH_BYTES)
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${salt.hex()}${digest.hex()}"


def check_password(stored: str, password: str) -> bool:
    """Whether `password` is the one `stored` (`hash_password`'s form) was made from."""
    match = _LINE.fullmatch("x:" + stored)
    if match is None:
        return False
    n, r, p = int(match["n"]), int(match["r"]), int(match["p"])
    expected = bytes.fromhex(match["hash"])
    digest = hashlib.scrypt(password.encode(), salt=bytes.fromhex(match["salt"]), n=n, r=r, p=p,
                            maxmem=256 * n * r + 1024 * 1024, dklen=len(expected))
    return hmac.compare_digest(digest, expected)


def read_users(path: str | os.PathLike) -> dict[str, str]:
    """User name → stored password hash; UsersFileError names the bad line. Blank lines and # comments pass."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UsersFileError(f"OPC UA users file {path}: {exc.strerror or exc}") from None
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        match = _LINE.fullmatch(line)
        if match is None or not USER_NAME.fullmatch(match["name"]):
            raise UsersFileError(f"OPC UA users file {path}, line {number}: expected NAME:scrypt$N$r$p$SALT$HASH "
                                 "(written by `cranegw opcua-passwd`)")
        users[match["name"]] = line.partition(":")[2]
    return users


def set_password(path: str | os.PathLike, name: str, password: str) -> None:
    """Add `name` to the users file, or replace its password; the file is written whole (mode 0640)."""
    if not USER_NAME.fullmatch(name):
        raise UsersFileError(f"user name {name!r}: 1 … 64 of A-Z a-z 0-9 _ . @ -")
    if not password:
        raise UsersFileError("an empty password is not a password")
    path = Path(path)
    users = read_users(path) if path.exists() else {}
    users[name] = hash_password(password)
    temporary = path.with_name(path.name + ".new")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o640)
    with os.fdopen(fd, "w") as out:
        out.write("".join(f"{user}:{stored}\n" for user, stored in users.items()))
    os.replace(temporary, path)
