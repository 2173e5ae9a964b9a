"""``seapose serve`` prints the addresses a browser can really open, not ``localhost`` for 0.0.0.0."""

from __future__ import annotations

from app.commands.serve import dashboard_urls


def test_all_interfaces_lists_every_ipv4_address_loopback_last():
    urls = dashboard_urls("0.0.0.0", 8080)
    assert urls and all(u.startswith("http://") and u.endswith(":8080/") for u in urls)
    assert "localhost" not in " ".join(urls)
    assert "http://127.0.0.1:8080/" in urls
    loop = [i for i, u in enumerate(urls) if "//127." in u]
    assert loop and loop[0] == len(urls) - len(loop)  # loopback after the LAN addresses


def test_one_address_is_that_address():
    assert dashboard_urls("192.0.2.7", 9000) == ["http://192.0.2.7:9000/"]
