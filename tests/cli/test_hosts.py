"""``view --host``: loopback unless ``--allow-remote``, a bounded name lookup, bracketed IPv6 URLs (issue 11.7)."""

from __future__ import annotations

import socket
import time

import pytest

from planner3d.cli import main
from planner3d.errors import PlannerError
from planner3d.viewer.hosts import check_bind_host, http_url


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "localhost", "127.0.0.2"])
def test_loopback_needs_no_flag(host: str) -> None:
    assert check_bind_host(host, allow_remote=False) is None


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", ""])
def test_beyond_loopback_is_refused_without_the_flag_and_warned_with_it(host: str) -> None:
    with pytest.raises(PlannerError, match="--allow-remote") as refused:
        check_bind_host(host, allow_remote=False)
    assert "patient images" in str(refused.value) and "without authentication" in str(refused.value)
    warning = check_bind_host(host, allow_remote=True)
    assert warning.startswith("WARNING") and "patient images" in warning and "authentication" in warning


def test_view_command_refuses_every_interface_without_allow_remote(capsys) -> None:
    assert main(["view", "--host", "0.0.0.0", "--duration", "0"]) == 2
    err = capsys.readouterr().err
    assert "--allow-remote" in err and "every interface" in err


def test_name_lookup_is_bounded_in_time(monkeypatch) -> None:
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a, **k: time.sleep(30))
    start = time.monotonic()
    with pytest.raises(PlannerError, match="no answer within 0.5 s"):
        check_bind_host("theatre-pc.example", allow_remote=True, timeout_s=0.5)
    assert time.monotonic() - start < 5


def test_unresolvable_host_is_refused() -> None:
    with pytest.raises(PlannerError, match="not a known host name"):
        check_bind_host("no-such-host.invalid", allow_remote=True)


def test_urls_bracket_ipv6() -> None:
    assert http_url("::1", 8080) == "http://[::1]:8080"
    assert http_url("::", 8080) == "http://[::1]:8080"
    assert http_url("127.0.0.1", 8081) == "http://127.0.0.1:8081"
    assert http_url("0.0.0.0", 8080) == "http://127.0.0.1:8080"
