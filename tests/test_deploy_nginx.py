"""The shipped nginx configuration (``deploy/nginx/ribcage.conf``) end to end: nginx started on
loopback with a self-signed certificate in front of a viewer, the page fetched over HTTPS and a
websocket client receiving the scene over wss.

The test runs the file as shipped, changing only what a test must: the listening addresses
(unprivileged loopback ports), the certificate paths and the backend's port. Each substitution must
match exactly once, so an edit of the shipped file that the test no longer understands fails here
rather than silently testing something else.

Under ``CI=true`` a missing nginx or openssl fails the test; elsewhere it is skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import ssl
import subprocess
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from server.wire import WireClient
from tests.server_support import eventually

CONFIG = Path(__file__).resolve().parent.parent / "deploy" / "nginx" / "ribcage.conf"
KEY = "proxy-key-77"
LUNG_LOBE = "/thorax/lungs/left/upper"
# A lecture with a long quiet stretch must not be cut by nginx.
MIN_LECTURE_S = 2 * 3600


def _missing(reason: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"deployment test cannot run under CI: {reason}")
    pytest.skip(reason)


def _tool(name: str) -> str:
    # Debian puts nginx in /usr/sbin, which is not on every user's PATH.
    found = shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin")
    if found is None:
        _missing(f"{name} is not installed (Debian: apt-get install -y {name})")
    return found


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _substitute(text: str, pattern: str, replacement: str) -> str:
    result, count = re.subn(pattern, replacement, text, flags=re.MULTILINE)
    assert count == 1, f"expected one {pattern!r} in {CONFIG.name}, found {count}"
    return result


def _seconds(value: str) -> float:
    units = {"ms": 0.001, "s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800, "M": 2592000, "y": 31536000}
    total = 0.0
    for number, unit in re.findall(r"(\d+)(ms|s|m|h|d|w|M|y)?", value):
        total += int(number) * units[unit or "s"]
    return total


def test_the_shipped_configuration_upgrades_websockets_and_outlasts_a_lecture():
    text = CONFIG.read_text()
    assert re.search(r"proxy_http_version\s+1\.1;", text)
    assert re.search(r"proxy_set_header\s+Upgrade\s+\$http_upgrade;", text)
    assert re.search(r"proxy_set_header\s+Connection\s+\$connection_upgrade;", text)
    for directive in ("proxy_read_timeout", "proxy_send_timeout"):
        match = re.search(rf"^\s*{directive}\s+(\S+);", text, re.MULTILINE)
        assert match, directive
        assert _seconds(match.group(1)) >= MIN_LECTURE_S, (directive, match.group(1))
    assert "--require-key" in text  # the advice travels with the file


@pytest.fixture
def certificate(tmp_path):
    openssl = _tool("openssl")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        [openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
        + ["-keyout", str(key), "-out", str(cert), "-days", "2", "-subj", "/CN=localhost"]
        + ["-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return cert, key


@pytest.fixture
def proxied(app_factory, certificate, tmp_path):
    """A viewer on 127.0.0.1 (as the docs start it: --require-key) behind nginx on loopback ports."""
    nginx = _tool("nginx")
    cert, key = certificate
    app = app_factory(require_key=True, presenter_key=KEY)
    tls_port, http_port = _free_port(), _free_port()
    site = CONFIG.read_text()
    site = _substitute(site, r"^(\s*)listen 443 ssl;$", rf"\g<1>listen 127.0.0.1:{tls_port} ssl;")
    site = _substitute(site, r"^(\s*)listen 80;$", rf"\g<1>listen 127.0.0.1:{http_port};")
    # IPv6 may be missing in a container; the IPv4 listeners carry the test.
    site = _substitute(site, r"^\s*listen \[::\]:443 ssl;\n", "")
    site = _substitute(site, r"^\s*listen \[::\]:80;\n", "")
    site = _substitute(site, r"ssl_certificate\s+\S+;", f"ssl_certificate {cert};")
    site = _substitute(site, r"ssl_certificate_key\s+\S+;", f"ssl_certificate_key {key};")
    site = _substitute(
        site, r"proxy_pass http://127\.0\.0\.1:8080;", f"proxy_pass http://127.0.0.1:{app.port};"
    )
    (tmp_path / "ribcage.conf").write_text(site)
    # What Debian's /etc/nginx/nginx.conf provides around a site, with every path in tmp_path. One
    # process, so no worker needs to switch user and reach the test's private directory.
    (tmp_path / "nginx.conf").write_text(
        f"""
daemon off;
master_process off;
pid {tmp_path}/nginx.pid;
error_log {tmp_path}/error.log info;
events {{ worker_connections 64; }}
http {{
    access_log {tmp_path}/access.log;
    client_body_temp_path {tmp_path}/client_body;
    proxy_temp_path {tmp_path}/proxy;
    fastcgi_temp_path {tmp_path}/fastcgi;
    uwsgi_temp_path {tmp_path}/uwsgi;
    scgi_temp_path {tmp_path}/scgi;
    include {tmp_path}/ribcage.conf;
}}
"""
    )
    command = [
        nginx,
        "-p",
        str(tmp_path),
        "-c",
        str(tmp_path / "nginx.conf"),
        "-e",
        str(tmp_path / "startup.log"),
    ]
    check = subprocess.run([*command, "-t"], check=False, capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert eventually(lambda: _listening(tls_port) or process.poll() is not None, 30.0)
        assert process.poll() is None, f"nginx exited:\n{process.stdout.read()}\n{_log(tmp_path)}"
        context = ssl.create_default_context(cafile=str(cert))
        yield app, tls_port, http_port, context
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0):
            return True
    except OSError:
        return False


def _log(folder: Path) -> str:
    return "\n".join(p.read_text() for p in folder.glob("*.log") if p.exists())


def test_the_page_and_the_websocket_work_through_nginx_over_tls(proxied):
    app, tls_port, _http_port, context = proxied
    with urllib.request.urlopen(f"https://127.0.0.1:{tls_port}/", context=context, timeout=30) as response:
        assert response.status == 200
        page = response.read()
    assert b'<div id="root">' in page and b"data-p=" in page  # viser's page, whole
    client = WireClient(f"wss://127.0.0.1:{tls_port}", ssl_context=context).start(timeout_s=30.0)
    try:
        # The scene replay and then the stream come through the proxy.
        assert any(name == LUNG_LOBE for _, name in client.nodes)
        before = client.update_count(LUNG_LOBE, "bones")
        assert client.wait_until(lambda: client.update_count(LUNG_LOBE, "bones") > before + 10, 30.0)
        # Behind the proxy the browser is a follower until it gives the key: --require-key works.
        assert client.wait_gui("Presenter key", timeout_s=30.0) and not client.has_gui("Pause")
        # Messages from the browser reach the server as well.
        client.set_value(client.find_gui("Presenter key").uuid, KEY)
        client.click(client.find_gui("Present").uuid)
        assert client.wait_until(lambda: client.has_gui("Pause"), 30.0)
        client.click(client.find_gui("Pause").uuid)
        assert eventually(lambda: app.sim.paused, 30.0)
    finally:
        client.close()


def test_plain_http_is_sent_to_https(proxied):
    _app, _tls_port, http_port, _context = proxied

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kwargs):
            return None

    opener = urllib.request.build_opener(NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as caught:
        opener.open(f"http://127.0.0.1:{http_port}/lecture?x=1", timeout=30)
    assert caught.value.code == 301
    assert caught.value.headers["Location"] == "https://127.0.0.1/lecture?x=1"
