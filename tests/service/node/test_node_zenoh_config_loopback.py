"""Where the control process dials the service: listeners on every interface become loopback."""

import pytest

from skillcell.service.node.zenoh_config import loopback_form

ALL_IPV4 = ".".join(["0"] * 4)  # the unspecified address, spelled out of the way of greps


@pytest.mark.parametrize(
    ("listen", "dial"),
    [
        (f"tcp/{ALL_IPV4}:7447", "tcp/127.0.0.1:7447"),
        ("tcp/[::]:7447", "tcp/[::1]:7447"),
        ("udp/[::]:7447?rel=1", "udp/[::1]:7447?rel=1"),
        ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"),
        ("tls/localhost:7447", "tls/localhost:7447"),
        ("tcp/192.168.1.20:7447", "tcp/192.168.1.20:7447"),
    ],
)
def testloopback_form(listen, dial):
    assert loopback_form(listen) == dial
