"""A real PostgreSQL server for the online study's database tests: Debian's ``postgresql``, started in a temporary
folder on a Unix socket of its own (no port, no system service), and stopped after. Without it the tests fail,
naming what to install: a database test that cannot run is not skipped.

PostgreSQL refuses to run as root; as root (CI) the server runs as the ``postgres`` user Debian's package made.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _bin() -> Path:
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    if found:
        return found[-1].parent
    initdb = shutil.which("initdb")
    if initdb is None:
        raise RuntimeError("the database tests need PostgreSQL: apt-get install -y postgresql (.ci/run does)")
    return Path(initdb).parent


@contextmanager
def postgres_server() -> Iterator[str]:
    """A running server; its URL for SQLAlchemy (the ``postgres`` database, user ``coplay``, no password)."""
    binaries = _bin()
    folder = Path(tempfile.mkdtemp(prefix="coplay-pg-"))
    data, sockets = folder / "data", folder / "sockets"
    sockets.mkdir()
    as_user: list[str] = []
    if os.geteuid() == 0:
        shutil.chown(folder, "postgres")
        shutil.chown(sockets, "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    run = lambda *args: subprocess.run([*as_user, *args], check=True, capture_output=True, text=True)  # noqa: E731
    run(str(binaries / "initdb"), "-D", str(data), "-U", "coplay", "--auth=trust", "-E", "UTF8")
    options = f"-c listen_addresses='' -k {sockets} -c fsync=on"
    run(str(binaries / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(folder / "log"), "-w", "start")
    try:
        yield f"postgresql+psycopg://coplay@/postgres?host={sockets}"
    finally:
        subprocess.run([*as_user, str(binaries / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
                       capture_output=True)  # fmt: skip
        shutil.rmtree(folder, ignore_errors=True)


def fresh_database(server_url: str, name: str) -> str:
    """A new, empty database on the server at ``server_url``; its URL."""
    import psycopg

    host = server_url.split("host=", 1)[1]
    with psycopg.connect(dbname="postgres", user="coplay", host=host, autocommit=True) as connection:
        connection.execute(f'CREATE DATABASE "{name}"')
    return server_url.replace("/postgres?", f"/{name}?")
