"""The loopback Ray cluster's ports: Ray refuses to start a node two of whose components share one
(a fresh clone's CI failed so, when two separately picked free ports came out the same)."""

from __future__ import annotations

import socket

from server.jobs.ray_loopback import free_ports


def test_the_ports_of_a_node_are_distinct_free_and_none_of_those_taken() -> None:
    taken = set(free_ports(20))
    for _ in range(20):
        ports = free_ports(5, taken)
        assert len(set(ports)) == 5 and not set(ports) & taken
        for port in ports:  # free: each can be bound now
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", port))
        taken.update(ports)
