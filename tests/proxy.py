"""Debian's nginx in front of coplay serve, for the proxy tests: the documented sites, started and stopped.

nginx is Debian's package (``.ci/run`` installs it, as it does chromium); without it the proxy tests fail, naming
what to install: a proxy test that cannot run is not skipped.
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"
NGINX_CONF = """
worker_processes 1;
daemon off;
pid {tmp}/nginx.pid;
error_log {tmp}/error.log warn;
events {{ worker_connections 256; }}
http {{
  access_log off;
  client_body_temp_path {tmp}/body;
  proxy_temp_path {tmp}/proxy;
  fastcgi_temp_path {tmp}/fastcgi;
  uwsgi_temp_path {tmp}/uwsgi;
  scgi_temp_path {tmp}/scgi;
{site}
}}
"""


def documented_site(page: str, fence: str, listen: int, upstreams: dict[str, int]) -> str:
    """The nginx site in ``docs/<page>``'s ``fence`` block, on ``listen`` without TLS, each documented upstream
    address (``127.0.0.1:8000``) replaced by its port here."""
    (site,) = re.findall(rf"```{fence}\n(.*?)```", (DOCS / page).read_text(), re.S)
    site = site.replace("listen 443 ssl;", f"listen 127.0.0.1:{listen};")
    for documented, port in upstreams.items():
        site = site.replace(documented, f"127.0.0.1:{port}")
    return "\n".join(line for line in site.splitlines() if not line.strip().startswith("ssl_"))


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def upstream_port(server, timeout: float = 10.0) -> int:
    """The port a ``tests.browser.Server`` behind a proxy listens on, from its "listening on" line."""
    deadline = time.monotonic() + timeout
    while not any("listening on" in line for line in server.stderr) and time.monotonic() < deadline:
        time.sleep(0.05)
    (line,) = [line for line in server.stderr if "listening on" in line]
    return int(re.search(r"listening on \S+:(\d+)", line).group(1))


@contextmanager
def nginx(folder: Path, site: str, listen: int) -> Iterator[subprocess.Popen]:
    """nginx serving ``site`` from ``folder`` until the block ends, once it answers on ``listen``."""
    binary = shutil.which("nginx") or "/usr/sbin/nginx"
    if not Path(binary).exists():
        raise RuntimeError("the proxy tests need Debian's nginx: apt-get install -y nginx (.ci/run does)")
    folder.mkdir(parents=True)
    conf = folder / "nginx.conf"
    conf.write_text(NGINX_CONF.format(tmp=folder, site=site))
    proxy = subprocess.Popen([binary, "-c", str(conf), "-p", str(folder)], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", listen), timeout=1).close()
                break
            except OSError:
                assert proxy.poll() is None, proxy.stderr.read().decode()
                assert time.monotonic() < deadline, "nginx did not start"
                time.sleep(0.05)
        yield proxy
    finally:
        proxy.terminate()
        proxy.wait(20)
